"""Structure and motion from lines (Bartoli–Sturm): :mod:`.from_scratch` (§6.2, cameras from line triplets)."""
