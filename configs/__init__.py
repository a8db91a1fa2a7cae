"""Shipped data, installed as `rtctl.configs`: configs, scenarios/, the DBC, the systemd unit.

Not code: rtctl reads these files with importlib.resources (rtctl.config.configs_dir).
"""
