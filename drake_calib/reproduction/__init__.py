"""Reproductions of the reference study: its simulation (Section 5) and experiment (Section 6)."""
