"""`demodiffusion train` and `demodiffusion policy info`: the pre-trained policy."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from app.output import emit
from demodiffusion_core.errors import ValidationError
from demodiffusion_core.policy.config import CONFIGS, get_config


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("train", help="train the generalist policy on a sim dataset",
                       description="Train the policy (EMA weights, resumable) and write one checkpoint file.")
    p.add_argument("--config", default="default", choices=sorted(CONFIGS), help="network and training budget")
    p.add_argument("--data", required=True, type=Path, nargs="+", metavar="DIR",
                   help="dataset folder(s) from `demodiffusion sim dataset`; several are trained on together "
                   "(e.g. the expert's and the person's datasets of the skill family)")
    p.add_argument("--out", required=True, type=Path, help="checkpoint to write")
    p.add_argument("--steps", type=int, help="override the config's number of training steps")
    p.add_argument("--seed", type=int, help="override the config's training seed (initial weights, batch order "
                   "and noise; 0 by default): several trainings of one recipe tell a lever from a retraining")
    p.add_argument("--init", type=Path, metavar="CKPT", help="fine-tune this checkpoint (its network, normalizers "
                   "and prompts) on --data instead of training from scratch; --config gives the training budget")
    p.add_argument("--resume", action="store_true", help="continue from <out>.state if present")
    p.add_argument("--loss-plot", type=Path, help="also write the loss curve as a PNG")
    p.add_argument("--threads", type=int, help="torch CPU threads (default: torch's choice); results are "
                   "reproducible for a given seed and thread count")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=run_train)

    info = sub.add_parser("policy", help="inspect a policy checkpoint").add_subparsers(dest="policy_command", required=True)
    i = info.add_parser("info", help="config, parameter count, dataset hash and training loss of a checkpoint")
    i.add_argument("--checkpoint", type=Path, help="checkpoint (default: the bundled policy)")
    i.add_argument("--json", action="store_true", help="print one JSON object")
    i.set_defaults(func=run_info)

    d = info.add_parser("sampling", help="copy a checkpoint with its sampling settings changed (weights unchanged)",
                        description="Write a copy of a checkpoint that samples differently: --clip-to-chunk on widens "
                        "DDIM's x0 clamp to the refined chunk's own range when refining (PolicyConfig.clip_to_chunk).")
    d.add_argument("--checkpoint", type=Path, help="source checkpoint (default: the bundled policy); never modified")
    d.add_argument("--clip-to-chunk", required=True, choices=("on", "off"), help="refinement's clamp covers the chunk")
    d.add_argument("--out", required=True, type=Path, help="the copy to write")
    d.add_argument("--json", action="store_true", help="print one JSON object")
    d.set_defaults(func=run_sampling)

    from app.commands import policy_serve

    policy_serve.register(info)  # `policy serve`: the websocket policy server (app/commands/policy_serve.py)


def run_train(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    import torch

    from demodiffusion_core.policy.train import train

    if args.threads:
        torch.set_num_threads(args.threads)
    config = get_config(args.config)
    if args.steps is not None:
        config = config.with_(train_steps=args.steps)
    if args.seed is not None:
        if args.seed < 0:
            raise ValidationError(f"--seed: {args.seed}, expected an integer >= 0")
        config = config.with_(seed=args.seed)
    bar = tqdm(total=config.train_steps, desc=f"train {config.name}", unit="step", file=sys.stderr)

    def progress(step: int, loss: float) -> None:
        bar.n = step
        bar.set_postfix(loss=f"{loss:.4f}", refresh=False)
        bar.update(0)

    result = train(config, args.data, args.out, resume=args.resume, progress=progress, init=args.init)
    bar.close()
    out = result.to_json()
    if args.loss_plot:
        from demodiffusion_core.evaluation.policy_plots import plot_loss_curve

        out["loss_plot"] = str(plot_loss_curve(result.losses, args.loss_plot, title=f"{config.name} ({config.objective})"))
    emit(out, args.json, lambda r: "\n".join(f"{k}: {v}" for k, v in r.items()))
    return 0


def run_info(args: argparse.Namespace) -> int:
    from demodiffusion_core.policy.bundled import bundled_checkpoint_path
    from demodiffusion_core.policy.checkpoint import file_hash, load_policy

    path = args.checkpoint or bundled_checkpoint_path()
    policy, meta = load_policy(path)
    losses = meta["train"].get("losses", [])
    result = {
        "checkpoint": str(path),
        "checkpoint_sha256": file_hash(path),
        "config": meta["config"],
        "parameters": policy.num_parameters,
        "dataset_hash": meta["dataset_hash"],
        "code_version": meta["code_version"],
        "text_encoder": meta["text_encoder"],
        "prompts": sorted(meta["prompt_embeddings"]),
        # Task names of the training episodes; None for a checkpoint written before they were recorded.
        "training_tasks": meta["train"].get("training_tasks"),
        "init": meta["train"].get("init"),
        "train_steps": meta["train"].get("steps"),
        "train_seconds": meta["train"].get("seconds"),
        "initial_loss": losses[0][1] if losses else None,
        "final_loss": losses[-1][1] if losses else None,
    }
    emit(result, args.json, lambda r: "\n".join(f"{k}: {v}" for k, v in r.items() if k != "config"))
    return 0


def run_sampling(args: argparse.Namespace) -> int:
    from demodiffusion_core.policy.bundled import bundled_checkpoint_path
    from demodiffusion_core.policy.checkpoint import derive_checkpoint, file_hash

    source = args.checkpoint or bundled_checkpoint_path()
    out = derive_checkpoint(source, args.out, clip_to_chunk=args.clip_to_chunk == "on")
    result = {"checkpoint": str(out), "checkpoint_sha256": file_hash(out), "source": str(source),
              "source_sha256": file_hash(source), "clip_to_chunk": args.clip_to_chunk == "on"}
    emit(result, args.json, lambda r: "\n".join(f"{k}: {v}" for k, v in r.items()))
    return 0
