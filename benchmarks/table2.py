"""The paper's Table 2 on the v0 envs, scored in every world the envs offer.

Rows: the paper's PPO (shipped, trained against the 2D GRU), our distilled students, the 3D
simulation baseline (IK + PD in MuJoCo, which needs no learned model), zero torque and random
torque. Columns, for each world (the paper's 2D GRU "learned", our joint-space world "joint",
MuJoCo physics): Track's mean wrist L1 and L2 error without and with the paper's waist push
(px), and Reach's success rate. Every method sees the same test episodes (`puba-eval`'s).

    python benchmarks/table2.py [--episodes 500] [--json runs/table2.json]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

from puba_agents.evaluate import evaluate
from puba_env.envs.backend_factory import DYNAMICS

#: Row label -> (evaluate() method, policy spec).
ROWS: dict[str, tuple[str, str | None]] = {
    "PPO (the paper's)": ("ppo", "pretrained:ppo"),
    "distilled (ours)": ("ppo", "pretrained:distilled"),
    "3D simulation": ("sim3d", None),
    "zero torque": ("zero", None),
    "random torque": ("random", None),
}


def table2(episodes: int = 500, seed: int = 0, worlds: tuple[str, ...] = DYNAMICS,
           rows: tuple[str, ...] = tuple(ROWS), log=print) -> dict[str, Any]:
    """{row: {world: {"track": {cond: summary}, "reach_success": float}}} for `rows` (labels
    of `ROWS`); the 3D simulation baseline is the same in every world (it simulates its own
    body), so it is run once."""
    out: dict[str, Any] = {"episodes": episodes, "seed": seed, "rows": {}}
    for label in rows:
        method, spec = ROWS[label]
        row = out["rows"][label] = {}
        for world in (worlds[:1] if method == "sim3d" else worlds):
            t0 = time.time()
            kw = dict(policy=spec or "pretrained", dynamics=world, episodes=episodes,
                      seed=seed, methods=(method,), log=lambda m: None)
            track = evaluate("Puba-Track-v0", push="waist", **kw)["results"][method]
            reach = evaluate("Puba-Reach-v0", push=None, **kw)["results"][method]["none"]
            row[world] = {"track": track, "reach_success": reach["success_rate"]}
            log(f"{label} on {world}: Track L2 {track['none']['l2']:.2f} / "
                f"{track['waist']['l2']:.2f} px, Reach {100 * reach['success_rate']:.1f} % "
                f"({time.time() - t0:.0f} s)")
        if method == "sim3d":
            for world in worlds[1:]:
                row[world] = row[worlds[0]]
    return out


def markdown(res: dict[str, Any], worlds: tuple[str, ...] = DYNAMICS) -> str:
    head = ["method"] + [f"{w}: Track L1 / L2, L1 / L2 pushed (px); Reach success"
                         for w in worlds]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for label, row in res["rows"].items():
        cells = []
        for w in worlds:
            t, r = row[w]["track"], row[w]["reach_success"]
            cells.append(f"{t['none']['l1']:.2f} / {t['none']['l2']:.2f}, "
                         f"{t['waist']['l1']:.2f} / {t['waist']['l2']:.2f}; {100 * r:.1f} %")
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--episodes", type=int, default=500, help="test episodes per cell")
    ap.add_argument("--seed", type=int, default=0, help="seed of the test episodes (default 0)")
    ap.add_argument("--json", type=Path, default=None, help="also write the results here")
    args = ap.parse_args(argv)
    t0 = time.time()
    res = table2(args.episodes, args.seed)
    print(markdown(res))
    print(f"\n({args.episodes} test episodes per cell, seeds {args.seed}.., "
          f"{time.time() - t0:.0f} s)")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        tmp = args.json.with_name(args.json.name + ".tmp")
        tmp.write_text(json.dumps(res, indent=2))
        tmp.replace(args.json)
        print(f"results: {args.json}")


if __name__ == "__main__":
    main()
