"""The scenario file format: :mod:`.schema` (pydantic models), :mod:`.errors` (one
``key: reason`` line per problem), :mod:`.load` (files, ``base =``, ``--set``)."""
