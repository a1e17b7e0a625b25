"""`puba-export-policy`: write a policy in PUBA's pickle-free format, e.g. to ship it.

`puba-train --export DIR` calls `export_policy` on the model it has just trained. An existing
Stable-Baselines3 run (a model zip and its VecNormalize pickle) is converted with

    puba-export-policy runs/ppo/reach96 --env Puba-Reach-v0 --out puba_agents/pretrained --trust-pickle

which unpickles the run's files once (hence `--trust-pickle`: only for runs you made or
trust) and writes `<name>_policy.pt` and `<name>_obs_stats.npz`, which load without running
code. The run's `train_summary.json` goes into the destination's `info.json` and its
`learning_curves.png` beside the policy, as for a fresh export.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
from pathlib import Path
from typing import Any, Sequence

from puba_agents.policy import NormalizedPolicy, pickle_refusal


def export_policy(policy: NormalizedPolicy, env_id: str, dest: str | Path,
                  summary: dict[str, Any] | None = None,
                  curves: str | Path | None = None) -> tuple[Path, Path | None]:
    """Write `policy` under the names `pretrained(env_id, directory=dest)` reads; record
    `summary` in `dest/info.json` and copy the learning-curve plot if given (what the folder
    held for the env id before is replaced, never left beside the new policy)."""
    from puba_agents.shipped import short_name
    name = short_name(env_id)
    dest = Path(dest)
    policy.env_id = env_id.split(":")[-1]
    files = policy.save(dest, name)
    plot = dest / f"{name}_learning_curves.png"
    if curves is not None and Path(curves).exists():
        shutil.copyfile(curves, plot)
    elif plot.exists():  # another policy's curves (e.g. a distilled one has none)
        plot.unlink()
    info_file = dest / "info.json"
    info = json.loads(info_file.read_text()) if info_file.exists() else {}
    info[policy.env_id] = summary or {}
    tmp = info_file.with_name(f".info.json.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(info, indent=2, sort_keys=True) + "\n")
    os.replace(tmp, info_file)
    return files


def sb3_files(src: str | Path, vecnormalize: str | Path | None = None) -> tuple[Path, Path | None]:
    """(model zip, VecNormalize pickle or None) of a run folder or a model zip."""
    from puba_agents.run_files import vecnormalize_for
    src = Path(src)
    if src.is_dir():
        src = src / "model.zip" if (src / "model.zip").exists() else src / "best_model.zip"
    if not src.is_file():
        raise FileNotFoundError(f"no SB3 model zip at {src}")
    if vecnormalize is not None:
        vn = Path(vecnormalize)
        if not vn.is_file():
            raise FileNotFoundError(f"no VecNormalize file {vn}")
        return src, vn
    try:
        return src, vecnormalize_for(src)
    except FileNotFoundError:
        return src, None


def convert_run(src: str | Path, env_id: str, dest: str | Path,
                vecnormalize: str | Path | None = None, *, trust: bool = False
                ) -> tuple[Path, Path | None]:
    """Convert an SB3 run (folder or zip, VecNormalize pickle found beside it) to the safe
    format in `dest`. Unpickles the run's files: needs `trust=True`."""
    model, vn = sb3_files(src, vecnormalize)
    if not trust:
        raise pickle_refusal(model, "a Stable-Baselines3 model zip")
    if vn is None:
        raise FileNotFoundError(f"no VecNormalize statistics beside {model}; give them with "
                                f"--vecnormalize (PUBA's policies are trained normalised)")
    policy = NormalizedPolicy.load_sb3(model, vn, env_id=env_id)
    run_dir = model.parent
    summary_file = run_dir / "train_summary.json"
    summary = json.loads(summary_file.read_text()) if summary_file.exists() else None
    return export_policy(policy, env_id, dest, summary, run_dir / "learning_curves.png")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="puba-export-policy", allow_abbrev=False, description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter,
                                epilog=__doc__.split("\n\n", 1)[1])
    p.add_argument("src", help="an SB3 run folder (model.zip + vecnormalize.pkl) or model zip")
    p.add_argument("--env", required=True, help="Puba-Reach-v0 or Puba-Track-v0")
    p.add_argument("-o", "--out", required=True, metavar="DIR", help="destination folder")
    p.add_argument("--vecnormalize", default=None, help="VecNormalize pickle (default: found "
                   "beside the zip)")
    p.add_argument("--trust-pickle", action="store_true",
                   help="allow unpickling SRC (it can run code: only for files you trust)")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        files = convert_run(args.src, args.env, args.out, args.vecnormalize,
                            trust=args.trust_pickle)
    except (ValueError, FileNotFoundError) as exc:
        print(f"puba-export-policy: error: {exc}", file=sys.stderr)
        return 2
    from puba_env.npz_mirror import mirror_path
    print("wrote " + ", ".join(str(f) for f in files if f is not None)
          + f" and the policy's torch-free mirror {mirror_path(files[0])}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
