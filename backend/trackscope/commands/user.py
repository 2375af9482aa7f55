"""``trackscope user``: manage engineer / viewer / admin accounts."""

from __future__ import annotations

import argparse
import getpass
import os
import secrets
import sys


def add_parser(subparsers) -> None:
    p = subparsers.add_parser("user", help="create or list user accounts", description=__doc__)
    sub = p.add_subparsers(dest="user_command", metavar="ACTION")
    c = sub.add_parser("create", help="create a user")
    c.add_argument("username")
    c.add_argument("--role", choices=("viewer", "engineer", "admin"), default="engineer")
    c.add_argument("--password", help="password (default: TRACKSCOPE_PASSWORD, else asked, else generated)")
    c.add_argument("--data-dir")
    c.add_argument("--database-url")
    c.set_defaults(func=create)
    ls = sub.add_parser("list", help="list users")
    ls.add_argument("--data-dir")
    ls.add_argument("--database-url")
    ls.set_defaults(func=list_users)
    p.set_defaults(func=lambda a: (p.print_help(), 2)[1])


def create(args: argparse.Namespace) -> int:
    from trackscope.auth.accounts import create_user
    from trackscope.config import apply_cli_overrides
    from trackscope.db.session import migrate, session_scope

    apply_cli_overrides(args.data_dir, args.database_url)
    migrate()
    password = args.password or os.environ.get("TRACKSCOPE_PASSWORD")
    generated = False
    if not password:
        if sys.stdin.isatty():
            password = getpass.getpass(f"password for {args.username}: ")
        if not password:
            password, generated = secrets.token_urlsafe(12), True
    try:
        with session_scope() as db:
            create_user(db, args.username, password, args.role)
    except ValueError as exc:
        print(f"trackscope user create: {exc}", file=sys.stderr)
        return 1
    if generated:
        print(password)
    print(f"created user {args.username} ({args.role})", file=sys.stderr)
    return 0


def list_users(args: argparse.Namespace) -> int:
    from sqlalchemy import select

    from trackscope.config import apply_cli_overrides
    from trackscope.db import models as m
    from trackscope.db.session import migrate, session_scope

    apply_cli_overrides(args.data_dir, args.database_url)
    migrate()
    with session_scope() as db:
        for u in db.scalars(select(m.User).order_by(m.User.username)):
            print(f"{u.username}\t{u.role}\t{'active' if u.active else 'disabled'}")
    return 0
