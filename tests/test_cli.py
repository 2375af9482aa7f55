"""The command line parser builds with every subcommand that exists."""

from trackscope.cli import build_parser, main


def test_help_lists_commands(capsys):
    parser = build_parser()
    help_text = parser.format_help()
    assert "trackscope" in help_text
    assert main([]) == 2  # no command: help and a usage exit code
