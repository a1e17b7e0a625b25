"""Every figure of the learned-model / MuJoCo gap, side by side (see `puba_agents.gap`).

    python benchmarks/model_gap.py [--model-path P] [--policies DIR] [--episodes 200]

`--policies` is a folder with the shipped file names (default: the shipped policies).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from puba_agents.gap import format_report, gap_report


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--model-path", nargs="+", default=None, metavar="FILE",
                   help="dynamics checkpoint (default: shipped); several: an ensemble, each "
                        "episode on one of them")
    ap.add_argument("--policies", default=None, help="folder of policies (default: shipped)")
    ap.add_argument("--reach", default=None, help="a Reach policy run folder or policy.pt")
    ap.add_argument("--track", default=None, help="a Track policy run folder or policy.pt")
    ap.add_argument("--episodes", type=int, default=200, help="test episodes per figure (default 200)")
    ap.add_argument("--seed", type=int, default=0, help="seed of the test episodes (default 0)")
    ap.add_argument("--json", default=None, help="also write the report here")
    args = ap.parse_args()
    from puba_agents.evaluate import load_policy
    from puba_agents.shipped import pretrained
    pols = {e: (load_policy(spec, e) if spec else pretrained(e, directory=args.policies))
            for e, spec in (("Puba-Reach-v0", args.reach), ("Puba-Track-v0", args.track))}
    t0 = time.time()
    rep = gap_report(pols, model_path=args.model_path, episodes=args.episodes, seed=args.seed,
                     log=lambda m: None)
    print(format_report(rep))
    print(f"\n({time.time() - t0:.0f} s)")
    if args.json:
        Path(args.json).write_text(json.dumps(rep, indent=2))


if __name__ == "__main__":
    main()
