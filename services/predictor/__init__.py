"""The prediction service: predicts the rest of recognized movements (paper §III)."""
