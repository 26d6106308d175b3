"""The Ares MuJoCo simulator service (``ares sim``)."""
