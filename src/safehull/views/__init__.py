"""Seeing a run: :mod:`.figures` (the paper's figures), :mod:`.report` (an HTML page),
:mod:`.animate` (a video); :mod:`.style` and :mod:`.scene` are what they share."""
