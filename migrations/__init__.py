"""The Alembic migrations, installed as package data of trackscope (see setup.py)."""
