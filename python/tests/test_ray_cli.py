"""`python -m adanav.ray`: the entry point runs a sharded evaluation and prints its summary."""

import os
import subprocess
import sys

import pytest

pytest.importorskip("ray")

from adanav import ray as adanav_ray  # noqa: E402


def test_the_entry_point(val, tmp_path):
    episodes, _ = val
    out = tmp_path / "run"
    p = subprocess.run([sys.executable, "-m", "adanav.ray", "--episodes", episodes, "--out",
                        str(out), "--workers", "1", "--limit", "3", "--batch", "2"],
                       capture_output=True, text=True, timeout=300,
                       cwd=os.path.dirname(os.path.abspath(__file__)))
    assert p.returncode == 0, p.stderr[-2000:]
    assert "3 episodes in" in p.stdout and "success" in p.stdout
    assert len(adanav_ray.read_records(out / "records.jsonl")) == 3
    assert (out / "metrics.json").exists()
