"""Prediction of the rest of a movement from its start (paper §III), and imitation of what was seen."""
