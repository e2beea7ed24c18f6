"""The committed compose file is the generator's output, and the generator scales."""

import subprocess
import sys
from pathlib import Path

import yaml

from forksight.bus.compose import AGV_SERVICES, compose_yaml


def test_committed_compose_is_generated_for_two_agvs():
    assert Path("docker-compose.yml").read_text() == compose_yaml(2)


def test_generator_makes_every_agv_stack():
    doc = yaml.safe_load(compose_yaml(5))
    cmds = [s["command"] for s in doc["services"].values()]
    assert len(cmds) == 2 + 5 * len(AGV_SERVICES)
    for i in range(1, 6):
        got = sorted(c[1] for c in cmds if c[2:4] == ["--agv", f"agv{i}"])
        assert got == sorted(AGV_SERVICES)
    assert doc["services"]["gateway"]["volumes"] == ["gateway-db:/var/lib/forksight"]


def test_generator_rejects_empty_fleet():
    r = subprocess.run(
        [sys.executable, "-m", "forksight", "compose", "--agvs", "0"],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 2
    assert r.stderr.strip().count("\n") == 0 and "at least 1" in r.stderr
