"""`puba-dynamics`: train, evaluate, export and inspect dynamics models.

    puba-dynamics train --data datasets/default --out runs/dyn_gru --minutes 30
    puba-dynamics train --data datasets/default --out runs/dyn_nodata --sources mocap
    puba-dynamics train --data datasets/default --out runs/dyn_mlp --arch mlp
    puba-dynamics eval --model-path runs/dyn_gru/best.pt --data datasets/default \\
        --ablation-nodata runs/dyn_nodata/best.pt --ablation-mlp runs/dyn_mlp/best.pt \\
        --out runs/eval
    puba-dynamics eval --data datasets/my_clips --split all   # every episode, per-clip table
    puba-dynamics export --model-path runs/dyn_gru/best.pt --out puba_env/data/dynamics_default.pt
    puba-dynamics info --model-path puba_env/data/dynamics_default.pt
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from puba_env.dataset import SOURCES, SPLITS, DatasetError
from puba_env.dynamics.checkpoint import CheckpointError, load_checkpoint, strip_for_release
from puba_env.dynamics.model import ARCHS, count_parameters


def _train(args: argparse.Namespace) -> int:
    from puba_env.dynamics.train import TrainConfig, train

    if args.action_size < 0:
        print(f"puba-dynamics: error: --action-size must be >= 0, got {args.action_size}",
              file=sys.stderr)
        return 2
    for name in ("batch", "window", "epochs", "hidden"):
        if getattr(args, name) <= 0:
            print(f"puba-dynamics: error: --{name} must be positive, got {getattr(args, name)}",
                  file=sys.stderr)
            return 2

    try:
        quantile = None if args.dx_loss_quantile.lower() == "none" else float(
            args.dx_loss_quantile)
    except ValueError:
        print(f"puba-dynamics: error: --dx-loss-quantile must be a number or 'none', got "
              f"{args.dx_loss_quantile!r}", file=sys.stderr)
        return 2
    cfg = TrainConfig(data=args.data, out=args.out, arch=args.arch, hidden=args.hidden,
                      action_size=args.action_size,
                      layers=args.layers, mlp_hidden=args.mlp_hidden, pose_input=args.pose_input,
                      pose_dropout=args.pose_dropout, hold_input=args.hold_input,
                      hold_share=args.hold_share, hold_weight=args.hold_weight,
                      pose_aux_weight=args.pose_aux_weight, keep_epochs=args.keep_epochs,
                      mlp_layers=args.mlp_layers, window=args.window, batch=args.batch,
                      lr=args.lr, epochs=args.epochs, epoch_windows=args.epoch_windows,
                      patience=args.patience, minutes=args.minutes, resume=args.resume,
                      sources=tuple(args.sources) if args.sources else None,
                      tensorboard=args.tensorboard, threads=args.threads, seed=args.seed,
                      progress=not args.no_progress, val_stride=args.val_stride,
                      bone_weight=args.bone_weight, init=args.init,
                      dx_loss_quantile=quantile,
                      focus_sources=tuple(args.focus_sources) if args.focus_sources else None,
                      focus_share=args.focus_share if args.focus_sources else 0.0)
    if not 0.0 <= args.pose_dropout < 1.0 or (args.pose_dropout > 0 and not (
            args.pose_input or args.hold_input)):
        print(f"puba-dynamics: error: --pose-dropout must lie in [0, 1) and needs --pose-input "
              f"or --hold-input, got {args.pose_dropout}", file=sys.stderr)
        return 2
    if not 0.0 <= args.focus_share < 1.0:
        print(f"puba-dynamics: error: --focus-share must lie in [0, 1), got "
              f"{args.focus_share}", file=sys.stderr)
        return 2
    if cfg.dx_loss_quantile is not None and not 0.5 <= cfg.dx_loss_quantile <= 1.0:
        print(f"puba-dynamics: error: --dx-loss-quantile must lie in [0.5, 1] or be 'none', "
              f"got {args.dx_loss_quantile}", file=sys.stderr)
        return 2
    if args.bone_weight < 0 or not np.isfinite(args.bone_weight):
        print(f"puba-dynamics: error: --bone-weight must be finite and >= 0, got "
              f"{args.bone_weight}", file=sys.stderr)
        return 2
    train(cfg)
    return 0


def _eval(args: argparse.Namespace) -> int:
    from puba_env.dynamics.evaluate import evaluate, summary_table
    from puba_env.dynamics.inference import default_weights_path

    model = args.model_path or default_weights_path()
    models: dict[str, str | Path] = {"gru": model}
    if args.ablation_nodata:
        models["no augmentation"] = args.ablation_nodata
    if args.ablation_mlp:
        models["single-step mlp"] = args.ablation_mlp
    if args.joint_model:
        models["joint-space"] = args.joint_model
    report = evaluate(models, args.data, args.out, steps=args.steps, stride=args.stride,
                      split=args.split, synthetic_sources=tuple(args.synthetic_sources),
                      threads=args.threads)
    print(summary_table(report))
    if report.get("clips"):
        from puba_env.dynamics.evaluate import clip_table
        print()
        print(clip_table(report))
    if args.out:
        print(f"wrote {Path(args.out) / 'ablation.csv'}, ablation.json, ablation.png")
    return 0


def _export(args: argparse.Namespace) -> int:
    from puba_env.dynamics.weights import export_mirror
    if Path(args.out).suffix == ".npz":
        print("error: --out names the checkpoint (e.g. model.pt); its torch-free mirror "
              "(.npz) is written beside it", file=sys.stderr)
        return 2
    load_checkpoint(args.model_path)  # refuse to ship a file that does not load
    dst = strip_for_release(args.model_path, args.out)
    npz = export_mirror(dst)
    print(f"wrote {dst} ({dst.stat().st_size / 1e6:.2f} MB) and its torch-free mirror {npz}")
    return 0


def _info(args: argparse.Namespace) -> int:
    ck = load_checkpoint(args.model_path)
    p = ck.payload
    info = {"path": str(ck.path), "config": ck.config.to_dict(),
            "parameters": count_parameters(ck.model), "epoch": ck.epoch,
            "best_val": ck.best_val, "train_seconds": p.get("train_seconds"),
            "train": p.get("train"), "resumable": "optimizer" in p,
            "dataset_counts": ck.stats.get("counts")}
    print(json.dumps(info, indent=2, default=str))
    return 0


def _joint_train(args: argparse.Namespace) -> int:
    from puba_env.dynamics.joint_space import train_main
    if args.focus_sources and not args.rollout:
        raise ValueError("--focus-sources weights the windows of a rollout fine-tune: give "
                         "--init and --rollout")
    if not 0.0 <= args.focus_share < 1.0:
        raise ValueError(f"--focus-share must lie in [0, 1), got {args.focus_share}")
    train_main(args.data, args.out, args.epochs, args.hidden, args.seed, args.threads,
               args.init, args.rollout, args.lr, args.windows_per_epoch,
               focus_sources=tuple(args.focus_sources or ()),
               focus_share=args.focus_share if args.focus_sources else 0.0)
    return 0


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="puba-dynamics", allow_abbrev=False, description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="command", required=True)

    t = sub.add_parser("train", allow_abbrev=False, help="train a dynamics model (or an ablation)")
    t.add_argument("--data", required=True, help="dataset directory (puba-data generate)")
    t.add_argument("-o", "--out", required=True, help="run directory for checkpoints and logs")
    t.add_argument("--arch", choices=ARCHS, default="gru",
                   help="gru: the paper's model; mlp: the single-step ablation")
    t.add_argument("--epochs", type=int, default=200, help="most epochs (default 200)")
    t.add_argument("--hidden", type=int, default=96, help="GRU hidden size, units (default 96)")
    t.add_argument("--action-size", type=int, default=48,
                   help="width of the torque embedding, units (default 48; 0: same as --hidden)")
    t.add_argument("--layers", type=int, default=1, help="GRU layers (default 1)")
    t.add_argument("--mlp-hidden", type=int, default=512,
                   help="--arch mlp: hidden width, units (default 512)")
    t.add_argument("--mlp-layers", type=int, default=3,
                   help="--arch mlp: hidden layers (default 3)")
    t.add_argument("--window", type=int, default=50, help="training window length T, steps of 20 ms (default 50)")
    t.add_argument("--batch", type=int, default=256, help="windows per batch (default 256)")
    t.add_argument("--lr", type=float, default=1e-3, help="Adam learning rate (default 1e-3)")
    t.add_argument("--epoch-windows", type=int, default=None,
                   help="windows per epoch (default: all training windows)")
    t.add_argument("--patience", type=int, default=8, help="early-stopping patience, epochs (default 8)")
    t.add_argument("--val-stride", type=int, default=10,
                   help="validation windows start every this many frames (default 10)")
    t.add_argument("--minutes", type=float, default=None, help="wall-clock budget in minutes (default: none)")
    t.add_argument("--resume", action="store_true", help="continue from OUT/last.pt")
    t.add_argument("--sources", nargs="+", choices=SOURCES, default=None,
                   help="train only on these sources (mocap: the no-augmentation ablation)")
    t.add_argument("--tensorboard", action="store_true", help="log to OUT/tb")
    t.add_argument("--threads", type=int, default=2,
                   help="torch threads (torch.set_num_threads) of the training (default 2)")
    t.add_argument("--seed", type=int, default=0, help="seed of the weights and batches (default 0)")
    t.add_argument("--no-progress", action="store_true", help="no tqdm bars")
    t.add_argument("--bone-weight", type=float, default=1.0,
                   help="penalty on bones longer than the body can project, on the "
                        "prediction and under random probe torques (0: off)")
    t.add_argument("--dx-loss-quantile", default="0.999",
                   help="offset errors are measured in this quantile of |dx| per keypoint "
                        "(default 0.999); 'none': in the output scale (the paper's loss)")
    t.add_argument("--init", default=None, metavar="FILE",
                   help="start from this checkpoint's weights (fine-tuning on new data); a "
                        "GRU smaller than --hidden / --action-size is widened first, keeping "
                        "what it computes")
    t.add_argument("--focus-sources", nargs="+", choices=SOURCES, default=None,
                   help="draw --focus-share of every epoch's windows from these sources "
                        "(e.g. policy: the policies' own rollouts)")
    t.add_argument("--focus-share", type=float, default=0.4,
                   help="share in [0, 1) of the windows drawn from --focus-sources (default 0.4)")
    t.add_argument("--hold-share", type=float, default=0.0,
                   help="share of every training batch replaced by still windows: the start "
                        "pose held by its exact holding torque (what MuJoCo does with it)")
    t.add_argument("--hold-weight", type=float, default=1.0,
                   help="weight of the still windows in the loss (the others weigh 1)")
    t.add_argument("--hold-input", action="store_true",
                   help="GRU: the torque embedding also reads the torque that holds the start "
                        "pose still (needs every start's pose); an --init model gains it with "
                        "zero weights")
    t.add_argument("--pose-input", action="store_true",
                   help="GRU: h_0 also reads the start's joint angles and velocities; a 2D "
                        "--init model gains them with zero weights")
    t.add_argument("--keep-epochs", action="store_true",
                   help="also keep every epoch's weights as OUT/epoch_NNN.pt")
    t.add_argument("--pose-aux-weight", type=float, default=0.0,
                   help="GRU: weight of an auxiliary loss on reading the 3D joint angles out "
                        "of every step's hidden state (training only; 0: off)")
    t.add_argument("--pose-dropout", type=float, default=0.0,
                   help="with --pose-input or --hold-input: share of windows trained "
                        "without their 3D pose, so that the model also starts from keypoints "
                        "alone")
    t.set_defaults(func=_train)

    e = sub.add_parser("eval", allow_abbrev=False, help="the paper's ablation evaluation (synthetic/mocap/idle)")
    e.add_argument("--model-path", default=None, metavar="FILE",
                   help="the 2D GRU checkpoint evaluated (default: the shipped weights)")
    e.add_argument("--data", default="datasets/default", metavar="DIR",
                   help="dataset directory (default datasets/default)")
    e.add_argument("-o", "--out", default=None, help="directory for ablation.csv/.json/.png")
    e.add_argument("--ablation-nodata", default=None, metavar="FILE", help="one more row: the no-augmentation ablation's checkpoint")
    e.add_argument("--ablation-mlp", default=None, metavar="FILE", help="one more row: the single-step MLP ablation's checkpoint")
    e.add_argument("--joint-model", default=None, metavar="FILE",
                   help="a joint-space model (*.joint.npz, e.g. the envs' default "
                        "puba_env/data/dynamics_joint.joint.npz) as one more row")
    e.add_argument("--steps", type=int, default=50,
                   help="rollout length, steps of 20 ms (default 50)")
    e.add_argument("--stride", type=int, default=50,
                   help="a test window starts every this many frames (default 50)")
    e.add_argument("--split", default="test", choices=SPLITS + ("all",),
                   help="episodes to evaluate on (all: every episode, e.g. a dataset of your "
                        "own clips made with `puba-data generate --frames 0 --bvh DIR`)")
    e.add_argument("--synthetic-sources", nargs="+", choices=SOURCES, default=["noise"],
                   metavar="SOURCE", help="sources counted as synthetic in the table, of "
                   + ", ".join(SOURCES) + " (default noise)")
    e.add_argument("--threads", type=int, default=2,
                   help="torch threads (torch.set_num_threads) of the evaluation (default 2)")
    e.set_defaults(func=_eval)

    x = sub.add_parser("export", allow_abbrev=False, help="copy a checkpoint without optimiser state, with its "
                       "torch-free mirror (.npz) beside it")
    x.add_argument("--model-path", required=True, metavar="FILE",
                   help="the checkpoint to export (e.g. a run's best.pt)")
    x.add_argument("-o", "--out", required=True,
                   help="the checkpoint to write (.pt); its mirror (.npz) goes beside it")
    x.set_defaults(func=_export)

    j = sub.add_parser("joint-train", allow_abbrev=False, help="fit a joint-space model (the envs' default "
                       "dynamics; see puba_env.dynamics.joint_space) for envs' model_path")
    j.add_argument("--data", required=True, help="dataset directory (puba-data generate/link)")
    j.add_argument("-o", "--out", required=True, help="model file to write, ending in .joint.npz")
    j.add_argument("--epochs", type=int, default=40, help="epochs (default 40)")
    j.add_argument("--hidden", type=int, default=256, help="hidden width, units (default 256)")
    j.add_argument("--seed", type=int, default=0, help="seed of the weights and batches (default 0)")
    j.add_argument("--threads", type=int, default=1,
                   help="torch threads (torch.set_num_threads) of the fit (default 1)")
    j.add_argument("--init", default=None, metavar="MODEL",
                   help="fine-tune this joint-space model on rollouts (needs --rollout)")
    j.add_argument("--rollout", type=int, default=0, metavar="K",
                   help="with --init: the loss is over K-step rollouts from each window's start")
    j.add_argument("--lr", type=float, default=None, help="rollout fine-tune's learning rate "
                   "(default 2e-4)")
    j.add_argument("--windows-per-epoch", type=int, default=200_000,
                   help="windows drawn per epoch (default 200000)")
    j.add_argument("--focus-sources", nargs="+", choices=SOURCES, default=None,
                   help="with --rollout: draw --focus-share of every epoch's windows from "
                        "these sources")
    j.add_argument("--focus-share", type=float, default=0.3,
                   help="share in [0, 1) of the windows drawn from --focus-sources (default 0.3)")
    j.set_defaults(func=_joint_train)

    i = sub.add_parser("info", allow_abbrev=False, help="print a checkpoint's config and training summary")
    i.add_argument("--model-path", required=True, metavar="FILE",
                   help="the checkpoint to describe")
    i.set_defaults(func=_info)
    return ap


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except (CheckpointError, DatasetError, FileNotFoundError, ValueError) as exc:
        print(f"puba-dynamics {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
