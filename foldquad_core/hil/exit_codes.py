"""Exit codes that both processes and ``foldquad run`` share."""

#: Exit code of either process when the peer vanished (link closed without the
#: end-of-run heartbeat): the other process is the one to blame.
EXIT_PEER_LOST = 4
#: Exit code for a config or usage error (as the ``foldquad`` command).
EXIT_USAGE = 2
