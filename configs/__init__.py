"""Shipped data, installed as `rtctl.configs`: configs, scenarios/, the DBC, the systemd unit.

Not code: rtctl reads these files with importlib.resources (rtctl.core.resources.configs_dir).
"""
