"""Trainers that produce partners and reference entries (behaviour cloning in `bc`)."""
