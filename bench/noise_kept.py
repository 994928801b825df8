"""Why refinement moves a correct chunk: how much of its own noise draw each prior keeps.

`python -m bench.noise_kept [--checkpoint CKPT ...] [--chunks expert|person] [--json]`
takes `bench fidelity`'s deviation apart (`evaluation.noise_kept`): at k = 0.1, 0.2 and
0.4, with 4 explicit noise draws per chunk, the share of the draw's own TCP displacement
that is still in the refined chunk's (`kept_fraction`), what is left beside it, and the
part the draws share (the pull) against each draw's own.

Chunks: `expert` (default) are `bench fidelity`'s, the robot expert's at every re-plan
of 4 expert episodes per paper task in held-out scenes (eval stream from seed 900000);
`person` are `bench.demo_fidelity`'s, the retargeted person's at every re-plan of the
eight evaluation demos executed kinematically in 4 evaluation scenes each (seeds 31000+).
Every checkpoint refines the same chunks with the same draws. One torch thread.
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from demodiffusion_core.version import code_version


def _chunks(kind: str, n_obs_steps: int, horizon: int):
    if kind == "person":
        from bench.demo_fidelity import demo_chunks

        return demo_chunks(4, 31000, n_obs_steps, horizon), "the eight evaluation demos, kinematic, 4 eval scenes each (31000+)"
    from bench.fidelity import EPISODES_PER_TASK, HELD_OUT_SEED, OPEN_LOOP, _expert_episodes
    from demodiffusion_core.evaluation.fidelity import chunks_from_episodes

    episodes = _expert_episodes(EPISODES_PER_TASK)
    return (chunks_from_episodes(episodes, horizon, n_obs_steps, OPEN_LOOP),
            f"expert episodes, 8 paper tasks x {EPISODES_PER_TASK}, eval stream seeds {HELD_OUT_SEED}+")


def run(checkpoints: list[str | None], kind: str = "expert") -> dict:
    import torch

    from demodiffusion_core.evaluation.noise_kept import LEVELS, measure_noise_kept, noise_kept_json
    from demodiffusion_core.policy.bundled import bundled_checkpoint_path
    from demodiffusion_core.policy.checkpoint import file_hash, load_policy

    torch.set_num_threads(1)
    start = time.perf_counter()
    paths = [Path(c) if c else bundled_checkpoint_path() for c in checkpoints]
    policies = [load_policy(p)[0] for p in paths]
    shape = {(p.config.n_obs_steps, p.config.horizon) for p in policies}
    if len(shape) != 1:
        raise SystemExit(f"checkpoints: observation steps / horizons {sorted(shape)}, expected one for all")
    n_obs, horizon = shape.pop()
    chunks, source = _chunks(kind, n_obs, horizon)
    out: dict = {"chunks": len(chunks), "kind": kind, "source": source, "seeds_per_chunk": 4, "checkpoints": {}}
    for path, policy in zip(paths, policies):
        levels = [measure_noise_kept(policy, chunks, k) for k in LEVELS]
        out["checkpoints"][str(path)] = {"sha256": file_hash(path), "levels": noise_kept_json(levels)}
    out.update({"threads": torch.get_num_threads(), "code_version": code_version(),
                "seconds": time.perf_counter() - start})
    return out


def describe(r: dict) -> str:
    lines = [f"{r['chunks']} {r['kind']} chunks ({r['source']}), {r['seeds_per_chunk']} draws each; "
             "TCP after 8 steps, medians in mm:"]
    for name, c in r["checkpoints"].items():
        lines.append(f"{name}:")
        for k, v in c["levels"].items():
            lines.append(f"  k={k} (sigma {v['sigma']:.3f}): moved {v['deviation_mm']:5.2f}; the draw alone "
                         f"{v['noise_mm']:5.2f}, kept {100 * v['kept_fraction']:5.1f} % ({v['kept_mm']:5.2f}), "
                         f"rest {v['rest_mm']:5.2f}; pull {v['pull_mm']:5.2f}, draw part {v['draw_mm']:5.2f}; "
                         f"rms {v['deviation_rms_mm']:5.2f} = pull {v['pull_rms_mm']:5.2f} (+) draw {v['draw_rms_mm']:5.2f}")
    lines.append(f"({r['seconds']:.0f} s)")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.noise_kept", description=__doc__.split("\n\n")[0])
    parser.add_argument("--checkpoint", action="append", help="policy checkpoint (repeatable; default: the bundled prior)")
    parser.add_argument("--chunks", choices=("expert", "person"), default="expert",
                        help="whose chunks: the robot expert's (bench fidelity's, default) or the retargeted person's")
    parser.add_argument("--json", action="store_true", help="print JSON")
    args = parser.parse_args(argv)
    for c in args.checkpoint or []:
        if not Path(c).is_file():
            parser.error(f"--checkpoint {c}: no such file")
    result = run(args.checkpoint or [None], args.chunks)
    print(json.dumps(result, indent=2) if args.json else describe(result))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
