"""The CLI table names every command module, and each module registers the name it is listed as."""

import argparse
import pkgutil

import pytest

from skillcell.service import cli, commands


def test_every_command_module_is_in_the_table():
    found = pkgutil.iter_modules(commands.__path__)
    modules = {m.name for m in found if not m.name.startswith("_")}
    assert modules == set(cli.COMMAND_MODULES.values())


@pytest.mark.parametrize("name", sorted(cli.COMMAND_MODULES))
def test_module_registers_its_command(name):
    parser = cli.build_parser(name)
    subparsers = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    assert list(subparsers.choices) == [name]


def test_full_parser_lists_all_commands(capsys):
    with pytest.raises(SystemExit) as exit_info:
        cli.main(["--help"])
    assert exit_info.value.code == 0
    out = capsys.readouterr().out
    for name in cli.COMMAND_MODULES:
        assert name in out
