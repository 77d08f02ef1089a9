"""Every command-line tool of the repository and the parser it builds.

`TOOLS`: {name: (module run as `python -m`, subcommand argv)}: the console scripts of pyproject.toml (each
entry point is the `main` of the module named here) and the `python -m` tools of examples/, bench/ and
converters/. `parser_of` runs a tool's module as `__main__` with `--help` and keeps the ArgumentParser
that `parse_args` is called on, before it parses anything: no tool's own code decides what is read.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import runpy
import sys

TOOLS = {
    "kepler-train": ("lerobot_kepler.training.cli", []),
    "kepler-probe": ("lerobot_kepler.evaluation.cli", []),
    "kepler-cache": ("lerobot_kepler.training.cache.cli", []),
    "kepler-monitor": ("lerobot_kepler.monitor.cli", []),
    "kepler-diagnose": ("lerobot_kepler.diagnostics.cli", []),
    "kepler-encode-dataset": ("lerobot_kepler.encode_dataset.cli", []),
    "kepler-pretrain-backbone": ("lerobot_kepler.pretraining.cli", []),
    "kepler-closed-loop": ("lerobot_kepler.closed_loop.cli", []),
    "kepler-synth-rh20t": ("kepler_fixtures.rh20t_synth", []),
    "kepler-convert-rh20t": ("converters.rh20t", []),
    "kepler-record-metaworld": ("converters.metaworld", []),
    "kepler-record-robosuite": ("converters.robosuite", []),
    "converters.rh20t.pipeline": ("converters.rh20t.pipeline", []),
    "converters.contact_sheet": ("converters.contact_sheet", []),
    "converters.robosuite.report_table": ("converters.robosuite.report_table", []),
    "converters.robosuite.plot": ("converters.robosuite.plot", []),
    "examples.act_comparison": ("examples.act_comparison", []),
    "examples.cache_dtypes": ("examples.cache_dtypes", []),
    "examples.demo": ("examples.demo", []),
    "examples.int8_probe": ("examples.int8_probe", []),
    "examples.objective_comparison": ("examples.objective_comparison", []),
    "examples.shuffled_gap": ("examples.shuffled_gap", []),
    "bench.converter": ("bench.converter", []),
    "bench.gpu": ("bench.gpu", []),
    "bench.kernel_paths": ("bench.kernel_paths", []),
    "bench.metaworld_render": ("bench.metaworld_render", []),
    "bench.run": ("bench.run", []),
}


class _ParseReachedError(Exception):
    def __init__(self, parser: argparse.ArgumentParser):
        super().__init__(parser.prog)
        self.parser = parser


def parser_of(tool: str) -> argparse.ArgumentParser:
    """The ArgumentParser `tool` parses its command line with (its first parse_known_args call)."""
    module, _ = TOOLS[tool]

    def catch(self, args=None, namespace=None):
        raise _ParseReachedError(self)

    saved_argv, saved = sys.argv, argparse.ArgumentParser.parse_known_args
    sys.argv = [tool, "--help"]
    argparse.ArgumentParser.parse_known_args = catch
    try:
        with contextlib.redirect_stdout(io.StringIO()):
            runpy.run_module(module, run_name="__main__", alter_sys=True)
    except _ParseReachedError as caught:
        return caught.parser
    finally:
        argparse.ArgumentParser.parse_known_args = saved
        sys.argv = saved_argv
    raise AssertionError(f"{tool}: {module} ran without parsing a command line")


def parsers(parser: argparse.ArgumentParser, name: str) -> list[tuple[str, argparse.ArgumentParser]]:
    """(name, parser) of `parser` and of each of its subcommands ("kepler-monitor score")."""
    found = [(name, parser)]
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sub, subparser in action.choices.items():
                found += parsers(subparser, f"{name} {sub}")
    return found
