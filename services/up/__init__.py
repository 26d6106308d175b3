"""``ares up`` / ``ares down`` / ``ares status``: run the stack under a supervisor."""
