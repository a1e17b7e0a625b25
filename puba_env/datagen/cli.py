"""`puba-data`: generate the dynamics model's training data, and look at it.

    puba-data generate --frames N --out DIR --seed S [--bvh DIR [--joint-map FILE]] [--h36m FILE]
    puba-data generate --frames 0 --bvh DIR --out DIR     # only your own clips (+ augmentation)
    puba-data generate --frames N --out DIR --ray [--address auto|HOST:PORT]  # shards on Ray
    puba-data inspect --data DIR [--sheet FILE]
    puba-data pool --data DIR [--out FILE] [--seed S] [--families paper|all|LIST]
    puba-data bones [--out FILE]      # the longest 2D length of each bone under physics
    puba-data link --data DIR... --out DIR   # one dataset of links to several, normalised as the first
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from puba_env.dataset import SOURCES, SPLITS, DatasetError, load_dataset
from puba_env.ray_cluster import add_ray_arguments


def _generate(args: argparse.Namespace) -> int:
    from puba_env.datagen.pipeline import GenerateConfig, generate
    from puba_env.mocap import MocapError, bvh_files, load_joint_map
    from puba_env.ray_cluster import RayMissingError
    files: list[str] = []
    if args.bvh is not None:
        try:
            files = [str(p) for p in bvh_files(args.bvh)]
        except MocapError as exc:
            print(f"error: --bvh {exc}", file=sys.stderr)
            return 2
    if args.h36m is not None and not Path(args.h36m).is_file():
        print(f"error: --h36m {args.h36m}: no such file", file=sys.stderr)
        return 2
    joint_map = None
    if args.joint_map is not None:
        if args.bvh is None:
            print("error: --joint-map applies to --bvh clips; give --bvh DIR", file=sys.stderr)
            return 2
        try:
            joint_map = load_joint_map(args.joint_map)
        except MocapError as exc:
            print(f"error: --joint-map {exc}", file=sys.stderr)
            return 2
    try:
        config = GenerateConfig(frames=args.frames, seed=args.seed, bvh_files=files,
                                h36m_file=args.h36m, frames_per_shard=args.frames_per_shard,
                                joint_map=joint_map, mix=args.mix)
    except ValueError as exc:
        print(f"error: --frames {args.frames}: {exc}" if args.frames <= 0 else f"error: {exc}",
              file=sys.stderr)
        return 2
    if args.address is not None and not args.ray:
        print("error: --address names the Ray cluster of --ray; add --ray", file=sys.stderr)
        return 2
    try:
        stats_path = generate(args.out, config, progress=not args.quiet, ray=args.ray,
                              address=args.address)
    except (RayMissingError, ConnectionError) as exc:  # no Ray here, or no cluster there
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except (DatasetError, ValueError, OSError) as exc:
        # Shards finished before the failure stay on disk and a rerun resumes after them; a
        # run that failed before its first shard has removed what it wrote.
        print(f"error: {exc}", file=sys.stderr)
        from puba_env.dataset import shard_paths
        kept = shard_paths(Path(args.out)) if Path(args.out).is_dir() else []
        if kept:
            print(f"{len(kept)} finished shard{'s' if len(kept) > 1 else ''} "
                  f"({kept[0].name} .. {kept[-1].name}) kept in {args.out}; fix the input "
                  f"and rerun the same command to resume after them", file=sys.stderr)
        else:
            print(f"no shard was finished; this run left nothing behind in {args.out}",
                  file=sys.stderr)
        return 1
    print(f"dataset: {Path(args.out).resolve()} (stats: {stats_path})")
    return 0


def counts_table(ds) -> str:
    """Frames per source (rows) and split (columns), as a markdown table."""
    lines = ["| source | " + " | ".join(SPLITS) + " | all |",
             "|---" * (len(SPLITS) + 2) + "|"]
    for s, name in enumerate(SOURCES):
        row = [int(np.sum((ds["source"] == s) & (ds["split"] == k))) for k in range(len(SPLITS))]
        lines.append(f"| {name} | " + " | ".join(map(str, row)) + f" | {sum(row)} |")
    tot = [int(np.sum(ds["split"] == k)) for k in range(len(SPLITS))]
    lines.append("| all | " + " | ".join(map(str, tot)) + f" | {len(ds)} |")
    return "\n".join(lines)


_BARS = " ▁▂▃▄▅▆▇█"


def coverage_report(ds, bins: int = 12) -> str:
    """Per-DoF coverage of the joint ranges, joint speeds and torques, as markdown.

    The histogram spans each DoF's joint range in `bins` bins (one character each, height
    relative to the fullest bin); "at limit" is the share of frames within 2 degrees of
    either end of the range.
    """
    from puba_env.agent import ProxyAgent
    agent = ProxyAgent()
    q, v = np.asarray(ds["qpos"]), np.asarray(ds["qvel"])
    a = np.asarray(ds["action"])
    a = a[np.all(np.isfinite(a), axis=1)] / agent.torque_limit
    lines = ["| DoF | range (deg) | histogram over the range | at limit | speed p50 / p95 / p99 "
             "(rad/s) | abs. torque / limit p50 / p95 / p99 |", "|---|---|---|---|---|---|"]
    near = np.radians(2.0)
    for j, name in enumerate(agent.dof_names):
        lo, hi = agent.lower[j], agent.upper[j]
        h, _ = np.histogram(q[:, j], bins=bins, range=(lo, hi))
        bars = "".join(_BARS[int(np.ceil(8 * c / max(h.max(), 1)))] for c in h)
        at_lim = np.mean((q[:, j] < lo + near) | (q[:, j] > hi - near))
        sp = np.percentile(np.abs(v[:, j]), [50, 95, 99])
        tq = np.percentile(np.abs(a[:, j]), [50, 95, 99]) if len(a) else np.zeros(3)
        lines.append(f"| {name} | {np.degrees(lo):.0f} to {np.degrees(hi):.0f} | `{bars}` | "
                     f"{100 * at_lim:.1f} % | {sp[0]:.2f} / {sp[1]:.2f} / {sp[2]:.2f} | "
                     f"{tq[0]:.2f} / {tq[1]:.2f} / {tq[2]:.2f} |")
    return "\n".join(lines)


def contact_sheet(ds, path: Path, per_family: int = 8, seed: int = 0) -> Path:
    """A PNG with one row of sample skeleton frames per motion family."""
    import cv2

    from puba_render.draw import canvas, draw_skeleton, draw_text, grid
    rng = np.random.default_rng(seed)
    families = ds.stats.get("families", [])
    mocap = ds["source"] == SOURCES.index("mocap")
    rows = []
    for code, name in enumerate(families):
        idx = np.nonzero(mocap & (ds["family"] == code))[0]
        if idx.size == 0:
            continue
        pick = np.sort(rng.choice(idx, size=min(per_family, idx.size), replace=False))
        cells = []
        for i in pick:
            img = draw_skeleton(canvas(), ds["keypoints"][i])
            cells.append(draw_text(img, f"{name} #{int(ds['episode'][i]) % 1000000}", (6, 16)))
        while len(cells) < per_family:
            cells.append(canvas())
        rows.extend(cells)
    if not rows:
        raise DatasetError(f"{ds.root}: no mocap frames to draw")
    sheet = grid(rows, cols=per_family, pad=2)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.stem + ".tmp.png")
    if not cv2.imwrite(str(tmp), cv2.cvtColor(sheet, cv2.COLOR_RGB2BGR)):
        raise OSError(f"cannot write {path}")
    tmp.replace(path)
    return path


def _inspect(args: argparse.Namespace) -> int:
    try:
        ds = load_dataset(args.data)
    except DatasetError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    print(f"dataset {Path(args.data).resolve()}: {len(ds)} frames, "
          f"{ds.episodes().size} episodes")
    print(counts_table(ds))
    fam = ds.stats.get("families", [])
    per_fam = {fam[c] if c < len(fam) else str(c): int(np.sum(ds["family"] == c))
               for c in np.unique(ds["family"])}
    print("frames per motion family:", ", ".join(f"{k} {v}" for k, v in per_fam.items()))
    print("coverage of the joint ranges, speeds and torques (all frames):")
    print(coverage_report(ds))
    sheet = Path(args.sheet) if args.sheet else Path(args.data) / "contact_sheet.png"
    try:
        print(f"contact sheet: {contact_sheet(ds, sheet).resolve()}")
    except (DatasetError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    return 0


def _pool(args: argparse.Namespace) -> int:
    from puba_env.pool import build_pool, default_pool_path
    try:
        ds = load_dataset(args.data)
        families = None
        if args.families == "paper":
            from puba_env.datagen.motions import PAPER_FAMILIES
            families = PAPER_FAMILIES
        elif args.families != "all":
            families = tuple(f.strip() for f in args.families.split(",") if f.strip())
        arrays = build_pool(ds, seed=args.seed, families=families)
    except DatasetError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    out = Path(args.out) if args.out else default_pool_path()
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(out.name + ".tmp")
    with open(tmp, "wb") as fh:
        np.savez_compressed(fh, **arrays)
    tmp.replace(out)
    sizes = ", ".join(f"{k} {v.shape[0]}" for k, v in arrays.items()
                      if k.endswith(("keypoints", "reach_targets", "track_offsets")))
    print(f"start-pose pool: {out.resolve()} ({out.stat().st_size / 1e6:.1f} MB; {sizes})")
    return 0


def _bones(args: argparse.Namespace) -> int:
    from puba_env.bones import default_bone_limits_path, measure_bone_maxima
    from puba_env.dataset import write_json_atomic
    limits = measure_bone_maxima(samples=args.samples, seed=args.seed)
    out = Path(args.out) if args.out else default_bone_limits_path()
    write_json_atomic(out, limits)
    for name, rest, mx in zip(limits["names"], limits["rest_px"], limits["max_px"]):
        print(f"{name:20s} rest {rest:6.2f} px  max {mx:6.2f} px  ({mx / rest:.3f} x rest)")
    print(f"bone limits: {out.resolve()}")
    return 0


def _link(args: argparse.Namespace) -> int:
    from puba_env.dataset import STATS_FILE, link_datasets
    try:
        out = link_datasets(args.out, [Path(s) for s in args.data])
    except DatasetError as exc:
        print(f"puba-data link: error: {exc}", file=sys.stderr)
        return 2
    counts = json.loads((out / STATS_FILE).read_text())["counts"]
    print(f"{counts['frames']} frames, {counts['episodes']} episodes from "
          f"{len(args.data)} datasets: {out.resolve()}")
    return 0


def main(argv: list[str] | None = None) -> int:
    from puba_env.datagen.pipeline import MIXES
    parser = argparse.ArgumentParser(prog="puba-data", allow_abbrev=False, description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    g = sub.add_parser("generate", allow_abbrev=False, help="generate (or resume) a dataset")
    g.add_argument("--frames", type=int, required=True,
                   help="about how many procedural frames (mocap-like plus augmented); 0: "
                        "none, a dataset of the --bvh / --h36m clips and their augmentation")
    g.add_argument("-o", "--out", required=True, help="output directory")
    g.add_argument("--seed", type=int, default=0, help="seed of the procedural frames (default 0)")
    g.add_argument("--bvh", help="directory of .bvh files to add as mocap")
    g.add_argument("--joint-map", help="JSON file {our keypoint: the rig's joint name} for BVH "
                                       "rigs whose names are not detected (e.g. "
                                       "{\"l_wrist\": \"hand_left\"}); overrides detection")
    g.add_argument("--h36m", help="Human3.6M data_3d_h36m.npz to add as mocap")
    g.add_argument("--frames-per-shard", type=int, default=20000,
                   help="frames per shard file (default 20000)")
    g.add_argument("--mix", choices=tuple(MIXES), default="coverage",
                   help="coverage (default): the whole range of motion and of torques, "
                        "pushes; paper: the paper's mocap/noise/reach/passive mix; rest: "
                        "starts at rest under zero, holding and near-holding torques (to "
                        "add to a coverage dataset)")
    add_ray_arguments(g, "make the shards as Ray tasks (the ray extra), one CPU each; the same "
                         "files as without it")
    g.add_argument("--quiet", action="store_true", help="no progress bar")
    g.set_defaults(func=_generate)
    i = sub.add_parser("inspect", allow_abbrev=False, help="counts per source and split, coverage of the joint "
                                       "ranges, speeds and torques, and a contact sheet")
    i.add_argument("--data", required=True, metavar="DIR", help="dataset directory")
    i.add_argument("--sheet", help="where to write the contact-sheet PNG "
                                   "(default DIR/contact_sheet.png of --data)")
    i.set_defaults(func=_inspect)
    p = sub.add_parser("pool", allow_abbrev=False, help="sample the envs' start-pose pool from a dataset")
    p.add_argument("--data", required=True, help="dataset directory made by `generate`")
    p.add_argument("-o", "--out", help="pool file (default: the one shipped in puba_env/data)")
    p.add_argument("--seed", type=int, default=0, help="seed of the sampling (default 0)")
    p.add_argument("--families", default="paper",
                   help="motion families the start poses, targets and trajectories come from: "
                        "'paper' (default: the paper's eight, so the tasks stay the "
                        "benchmark's), 'all', or a comma-separated list")
    p.set_defaults(func=_pool)
    k = sub.add_parser("link", allow_abbrev=False, help="one dataset of links to the shards of several, "
                                    "normalised as the first")
    k.add_argument("--data", nargs="+", required=True, metavar="DIR",
                   help="dataset directories (the first sets the normalisation statistics)")
    k.add_argument("-o", "--out", required=True, help="the new dataset's directory")
    k.set_defaults(func=_link)
    b = sub.add_parser("bones", allow_abbrev=False, help="measure the longest 2D length of each bone over the "
                                     "joint ranges (the envs' bone limits)")
    b.add_argument("-o", "--out", help="JSON file (default: the one shipped in puba_env/data)")
    b.add_argument("--samples", type=int, default=400_000,
                   help="random poses measured (default 400000)")
    b.add_argument("--seed", type=int, default=0, help="seed of the poses (default 0)")
    b.set_defaults(func=_bones)
    args = parser.parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    raise SystemExit(main())
