"""The hint after an interrupted run reproduces it: following it word for word (no scene,
no --set options) continues the same set-up to the same end, and /parameters stays true
(the hint once dropped the --set options, ended the run early and marked it complete)."""

from __future__ import annotations

import re
import shlex

import pytest

from conftest import read_frames, small_scene, status_of, write_scene

pytestmark = pytest.mark.usefixtures("one_thread")


def test_following_the_hint_after_ctrl_c_finishes_the_same_run(in_tmp, cli, monkeypatch):
    from sphsim.solver.simulation import Simulation

    write_scene("s.toml", small_scene(2))
    args = ["s.toml", "-q", "--set", "time.duration=0.03", "--set", "eos.sound_speed=25"]
    res = cli("run", *args, "--out", "ref.h5")
    assert res.exit_code == 0, res.output
    real = Simulation.advance

    def ctrl_c_at_step_40(self):
        if self.steps == 40:
            raise KeyboardInterrupt
        return real(self)

    monkeypatch.setattr(Simulation, "advance", ctrl_c_at_step_40)
    res = cli("run", *args)
    monkeypatch.setattr(Simulation, "advance", real)
    assert res.exit_code == 130, res.output
    hint = re.search(r"continue with: (sphsim run [^(]*?) \(", res.stderr).group(1)
    assert hint == "sphsim run --resume small.h5"
    res = cli(*shlex.split(hint)[1:])
    assert res.exit_code == 0, res.output
    st = status_of("small.h5")
    assert st["state"] == "complete" and st["time"] == pytest.approx(0.03)
    got, want = read_frames("small.h5"), read_frames("ref.h5")
    assert len(got) == len(want) == 7
    for a, b in zip(got, want):
        assert a["step"] == b["step"] and a["position"].tobytes() == b["position"].tobytes()
    import h5py
    import json

    with h5py.File("small.h5", "r") as f, h5py.File("ref.h5", "r") as g:
        assert json.loads(f["parameters"][()]) == json.loads(g["parameters"][()])
