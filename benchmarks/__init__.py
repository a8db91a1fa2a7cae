"""`scripts/bench`: the project's performance figures. Not part of the installed package."""
