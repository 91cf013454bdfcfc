"""``deeperradar-run``'s defaults live in one place: ``RuntimeConfig`` (and ``EmulateConfig``).

The flags that set a config field carry ``default=argparse.SUPPRESS``, so a flag not given is
absent from the namespace and the config's own default holds; the help shows that default.
"""

from __future__ import annotations

import argparse
import dataclasses

import pytest

from deeperradar.runtime import cli
from deeperradar.runtime.config import EmulateConfig, RuntimeConfig

FLAGS = [(d, f, RuntimeConfig) for d, f in cli._RUNTIME_FLAGS.items()]
FLAGS += [(d, f, EmulateConfig) for d, f in cli._EMULATE_FLAGS.items()]


def _action(dest: str) -> argparse.Action:
    (action,) = [a for a in cli.build_parser()._actions if a.dest == dest]
    return action


@pytest.mark.parametrize(("dest", "field", "config"), FLAGS)
def test_a_shared_flag_has_no_default_of_its_own(dest: str, field: str, config: type) -> None:
    action = _action(dest)
    assert action.default is argparse.SUPPRESS
    default = {f.name: f.default for f in dataclasses.fields(config)}[field]
    assert action.help is not None and action.help.endswith(f"({default})")


def test_flags_not_given_leave_the_configs_defaults() -> None:
    config = cli.config_from_args(cli.build_parser().parse_args(["--emulate", "--no-auth"]))
    assert config == dataclasses.replace(
        RuntimeConfig(),
        emulate=EmulateConfig(),
        can_key=config.can_key,
        host_freshness=config.host_freshness,
        outage_budget_s=config.outage_budget_s,
    )


def test_flags_given_reach_the_config() -> None:
    args = cli.build_parser().parse_args(
        ["--emulate", "--no-auth", "--ort-threads", "3", "--retries", "0", "--emulate-drop", "0.5"]
    )
    config = cli.config_from_args(args)
    assert (config.ort_threads, config.retries) == (3, 0)
    assert config.emulate is not None and config.emulate.drop == 0.5
