"""Accounts, roles, login sessions and API keys: the domain below both the storage (``db``) users and the
HTTP edge (``api``). ``roles`` is dependency-free so that the command line can build its parser cheaply."""
