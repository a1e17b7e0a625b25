"""The paper's Table 2 script (`benchmarks/table2.py`) on a few episodes: every row in every
world, and the figures the script prints are the ones `puba-eval` gives."""

import runpy
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def test_table2_scores_every_row_in_every_world(tmp_path):
    mod = runpy.run_path(str(ROOT / "benchmarks" / "table2.py"))
    assert list(mod["ROWS"]) == ["PPO (the paper's)", "distilled (ours)", "3D simulation",
                                 "zero torque", "random torque"]
    # The 3D simulation (20 s on 3 episodes here) is puba-eval's own, tested with it.
    rows = tuple(r for r in mod["ROWS"] if r != "3D simulation")
    res = mod["table2"](episodes=3, seed=5, rows=rows, log=lambda m: None)
    worlds = ("learned", "joint", "mujoco")
    assert tuple(res["rows"]) == rows
    for row in res["rows"].values():
        assert set(row) == set(worlds)
        for w in worlds:
            t = row[w]["track"]
            assert 0 < t["none"]["l2"] <= t["none"]["l1"] and 0 < t["waist"]["l2"]
            assert 0.0 <= row[w]["reach_success"] <= 1.0
    rows = res["rows"]
    for w in worlds:  # zero torque tracks nothing: every controller beats it, but random
        zero = rows["zero torque"][w]["track"]["none"]["l2"]
        for label in ("PPO (the paper's)", "distilled (ours)"):
            assert rows[label][w]["track"]["none"]["l2"] < zero
    from puba_agents.evaluate import evaluate
    again = evaluate("Puba-Track-v0", policy="pretrained:distilled", dynamics="joint",
                     push="waist", episodes=3, seed=5, methods=("ppo",), log=lambda m: None)
    assert np.isclose(again["results"]["ppo"]["waist"]["l2"],
                      rows["distilled (ours)"]["joint"]["track"]["waist"]["l2"])
    md = mod["markdown"](res)
    assert md.count("\n") == 5 and "| PPO (the paper's) |" in md

