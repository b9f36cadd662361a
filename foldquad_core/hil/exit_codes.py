"""Exit codes that both processes and ``foldquad run`` share."""

#: Exit code of either process when the peer vanished (link closed without the
#: end-of-run heartbeat): the other process is the one to blame.
EXIT_PEER_LOST = 4
#: Exit code for a config or usage error (as the ``foldquad`` command).
EXIT_USAGE = 2
#: Exit code of the SITL in lockstep when the controller has not answered a tick for
#: ``sitl.lockstep_timeout_s`` of wall time (hung or stopped, link still open).
EXIT_LOCKSTEP_TIMEOUT = 5
