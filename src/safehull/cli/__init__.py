"""The command line, ``safehull``: :mod:`.main` (the parser, signals, exit codes) and one
module per command group, each adding its own sub-commands."""
