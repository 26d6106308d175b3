"""The imitation service: the robot performs back the movements it saw on a stream."""
