"""The exit codes of every rtctl command, in one table (the README's "Exit codes")."""

EXIT_OK = 0          # done
EXIT_INTERNAL = 1    # a bug: an internal error (RTCTL_DEBUG=1 shows the traceback)
EXIT_CONFIG = 2      # the user's mistake: bad config, scenario, request or usage
EXIT_LINK = 3        # the link or the device failed
EXIT_FAULT = 4       # the run stopped on a fault
EXIT_LOG = 5         # the run's log is not whole: a write failed (disk full, directory gone)
