"""`demodiffusion studio`: the REST API (and the viser UI) over one studio service.

Binds to 127.0.0.1 by default. A non-loopback `--host` needs a token: the one given
with `--token`, or a generated one, printed at start. Ctrl-C stops the server, cancels
running jobs (a cancelled rollout's MCAP stays readable) and closes the index.
"""
from __future__ import annotations

import argparse
import ipaddress
import os
import secrets
import sys
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("studio", help="start the studio: REST API, viser UI, example demos",
                       description="Start the studio service with the embedded defaults (simulated robot, bundled "
                       "policy, example demos on first start): the REST API under /api and, unless --headless, "
                       "the viser 3D UI.")
    p.add_argument("--host", default="127.0.0.1", help="address to bind (default 127.0.0.1; others need a token)")
    p.add_argument("--port", type=int, default=8000, help="REST API port (default 8000)")
    p.add_argument("--viser-port", type=int, default=8080, help="viser UI port (default 8080)")
    p.add_argument("--data-dir", type=Path, default=Path("recordings"), help="data folder (default recordings/)")
    p.add_argument("--token", help="API token (required off loopback; generated and printed when not given)")
    p.add_argument("--headless", action="store_true", help="the API only, without the viser UI")
    p.add_argument("--no-examples", action="store_true", help="do not create the example demos on first start")
    p.add_argument("--checkpoint", type=Path, help="policy checkpoint (default: the bundled policy)")
    p.add_argument("--policy", metavar="ws://HOST:PORT", help="use a remote policy server (`demodiffusion policy serve`) "
                   "instead of a checkpoint, for previews and rollouts")
    p.add_argument("--robot", choices=("sim", "franka"), default="sim",
                   help="franka: also offer the real Franka at --robot-ip (REST robot: \"franka\"; kinematic "
                   "retargeting and teleop only; rollouts ask for confirmation)")
    p.add_argument("--robot-ip", help="the Franka's FCI address (with --robot franka; 127.0.0.1 for franky-sim)")
    p.add_argument("--table-z", type=float, default=0.0,
                   help="the table plane's height in the Franka's base frame, metres (its safety floor)")
    p.set_defaults(func=run)


def is_loopback(host: str) -> bool:
    """True for localhost and loopback addresses (127.0.0.0/8, ::1)."""
    if host.strip().lower() == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


def resolve_token(host: str, token: str | None) -> tuple[str | None, bool]:
    """(token to require, whether it was generated): off loopback a token is mandatory."""
    if token:
        return token, False
    if is_loopback(host):
        return None, False
    return secrets.token_urlsafe(24), True


def _set_torch_threads() -> None:
    """One torch thread unless the user chose (OMP_NUM_THREADS): the API, the jobs and
    the UI share the CPU, and on 2 shared cores two threads spin against each other
    (`demodiffusion bench api`: preview k = 0.2 p50 121 ms with 1 thread, 5.7 s with 2)."""
    if "OMP_NUM_THREADS" in os.environ:
        return
    import torch

    torch.set_num_threads(1)


def run(args: argparse.Namespace) -> int:
    import uvicorn

    from server.api import create_app
    from server.service import ServiceConfig, StudioService

    token, generated = resolve_token(args.host, args.token)
    robots = ()
    if args.robot == "franka":
        if not args.robot_ip:
            print("demodiffusion studio: error: --robot franka needs --robot-ip IP (the robot's FCI address)", file=sys.stderr)
            return 2
        from server.robots import franka_spec

        robots = (franka_spec(args.robot_ip, table_z=args.table_z),)
    _set_torch_threads()
    service = StudioService(ServiceConfig(data_dir=args.data_dir, policy_path=args.checkpoint, policy_url=args.policy,
                                          seed_examples=not args.no_examples,
                                          viser_port=None if args.headless else args.viser_port, robots=robots))
    service.start()
    viewer = None
    try:
        host = f"[{args.host}]" if ":" in args.host else args.host
        if not args.headless:
            try:
                from app.studio.viewer import launch_viewer
            except ImportError as exc:
                print(f"demodiffusion studio: error: the viser UI is not available ({exc}); "
                      "run with --headless for the API alone", file=sys.stderr)
                return 2
            # The viser UI cannot check the API token, so off loopback it stays on 127.0.0.1
            # (reach it through an SSH tunnel); only the token-checked API is exposed.
            viser_host = args.host if is_loopback(args.host) else "127.0.0.1"
            viewer = launch_viewer(service, host=viser_host, port=args.viser_port, api_url=f"http://{host}:{args.port}")
        app = create_app(service, token=token)
        query = f"?token={token}" if token else ""
        print(f"DemoDiffusion Studio API: http://{host}:{args.port}/{query}  (docs: http://{host}:{args.port}/docs{query})",
              flush=True)
        if viewer is not None:
            if is_loopback(args.host):
                print(f"viser UI: http://{host}:{args.viser_port}/", flush=True)
            else:
                print(f"viser UI: http://127.0.0.1:{args.viser_port}/ (loopback only: it has no token check; "
                      f"use an SSH tunnel, e.g. ssh -L {args.viser_port}:127.0.0.1:{args.viser_port} HOST)", flush=True)
        if generated:
            print(f"API token (generated; send 'Authorization: Bearer <token>' or ?token=): {token}", flush=True)
        print(f"data folder: {service.storage.data_dir}", flush=True)
        try:
            uvicorn.Server(uvicorn.Config(app, host=args.host, port=args.port, log_level="warning")).run()
        except KeyboardInterrupt:  # uvicorn shut down gracefully, then re-raises Ctrl-C
            pass
        print("stopping: cancelling jobs, closing the index", file=sys.stderr, flush=True)
    finally:
        if viewer is not None:
            viewer.close()
        service.close()
    return 0
