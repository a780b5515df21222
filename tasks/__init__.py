"""Tasks of Stulp & Schaal (2011): via-point (section IV) and pick-and-place (section V)."""
