"""`demodiffusion policy serve`: the policy behind openpi's websocket protocol.

Registered under the `policy` command by `app.commands.train`; see
`server/policy_server.py` for the protocol and README "Interop" for the fields a
DemoDiffusion client sends.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def register(policy_sub: argparse._SubParsersAction) -> None:
    s = policy_sub.add_parser("serve", help="serve the policy over openpi's websocket protocol (+ refinement fields)",
                              description="Serve a policy checkpoint the way openpi's websocket policy server does "
                              "(msgpack-numpy frames, metadata on connect, infer -> {'actions'}), with DemoDiffusion's "
                              "init_actions / noise_level / seed fields. Clients: --policy ws://HOST:PORT.")
    s.add_argument("--checkpoint", type=Path, help="checkpoint (default: the bundled policy)")
    s.add_argument("--host", default="127.0.0.1", help="address to bind (default 127.0.0.1: this machine only)")
    s.add_argument("--port", type=int, default=8001, help="port (default 8001; openpi's 8000 is the studio API's)")
    s.add_argument("--threads", type=int, default=None, help="torch CPU threads (default: torch's choice)")
    s.add_argument("--json", action="store_true", help="print one JSON object (the metadata and URL) once listening")
    s.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import torch

    from demodiffusion_core.policy.bundled import bundled_checkpoint_path
    from demodiffusion_core.policy.checkpoint import file_hash, load_policy
    from server.policy_server import PolicyServer

    if args.threads:
        torch.set_num_threads(args.threads)
    path = args.checkpoint or bundled_checkpoint_path()
    policy, _ = load_policy(path)
    server = PolicyServer(policy, args.host, args.port, checkpoint_sha256=file_hash(path))
    try:
        port = server.port
    except OSError as exc:
        print(f"demodiffusion policy serve: error: cannot listen on {args.host}:{args.port} ({exc})", file=sys.stderr)
        return 2
    info = {"url": f"ws://{args.host}:{port}", "checkpoint": str(path), "metadata": server.metadata}
    if args.json:
        print(json.dumps(info), flush=True)
    else:
        print(f"serving {server.metadata['name']} ({path}) on {info['url']} (health: http://{args.host}:{port}/healthz); "
              "Ctrl-C stops", file=sys.stderr, flush=True)
    try:
        server.serve_forever()
    except KeyboardInterrupt:
        pass
    finally:
        server.close()
    return 0
