"""The demo line, reference and runs, installed as package data of trackscope (see setup.py)."""
