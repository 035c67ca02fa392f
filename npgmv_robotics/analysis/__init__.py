"""Analysis of designs: closed-loop stability margins of the loop that runs (margins.py)."""
