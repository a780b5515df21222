"""Tasks of Stulp & Schaal (2011): the via-point task (section IV) and pick-and-place (section V)."""
