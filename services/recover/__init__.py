"""``ares recover``: rewrite an unfinished MCAP file into a valid one."""
