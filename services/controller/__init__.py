"""The controller service: performs primitives on command (paper §IV, Fig. 3)."""
