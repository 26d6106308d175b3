"""``ares credentials``: make the Zenoh users and passwords of a deployment."""
