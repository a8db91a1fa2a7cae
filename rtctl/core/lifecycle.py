"""The lifecycle states of a run, as plain ints (compared once per cycle; the log's state_id).

    configured -> armed (valve enabled) -> running -> stopping;  any state -> fault

rtctl/runtime/supervisor.py makes every transition; STATE_NAMES[state] is the name.
"""

CONFIGURED, ARMED, RUNNING, STOPPING, FAULT = range(5)
STATE_NAMES: tuple[str, ...] = ("configured", "armed", "running", "stopping", "fault")
