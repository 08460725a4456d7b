"""The bottom layer: small helpers every other layer may use (files, JSON). No NumPy, no SymPy."""
