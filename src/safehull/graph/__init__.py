"""The team's communication graph (Sec. 2.5): :mod:`.containment` (Laplacian blocks,
containment weights, the fixed-time bound), :mod:`.generators` (graphs for large teams)."""
