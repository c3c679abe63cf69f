"""What a run measured: :mod:`.run` (metrics.json), :mod:`.hull` (distances to the
leaders' hull), :mod:`.margins` (pair margins from positions)."""
