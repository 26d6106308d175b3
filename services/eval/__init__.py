"""``ares eval``: Table I on this project's data (see ``services.eval.main``)."""
