"""``ares perform``: ask the controller to perform a primitive."""
