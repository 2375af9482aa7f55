"""The dashboard pages and their static files, installed as package data of trackscope (see setup.py)."""
