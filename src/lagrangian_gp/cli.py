# SPDX-License-Identifier: MIT
"""The ``lgp`` command line."""

from __future__ import annotations

import argparse
import json
import sys

EPILOG_REPRODUCE = """examples:
  lgp reproduce fig4                 # writes results/fig4.json, results/fig4_*.png, results/fig4.npz
  lgp reproduce fig4 fig5 --out out  # both two-link figures, one shared fit
  lgp reproduce --list               # what can be reproduced
"""


def _reproduce(args) -> int:
    from .experiments.registry import REGISTRY, run

    if args.list or not args.names:
        for k, (desc, _) in sorted(REGISTRY.items()):
            print(f"{k:8s} {desc}")
        return 0 if args.list else 2
    unknown = [n for n in args.names if n not in REGISTRY]
    if unknown:
        print(f"lgp reproduce: unknown experiment(s) {unknown}; available: {sorted(REGISTRY)}", file=sys.stderr)
        return 2
    for name in args.names:
        print(f"[lgp] reproducing {name} -> {args.out}/", file=sys.stderr, flush=True)
        metrics = run(name, args.out, small=args.small, seed=args.seed)
        print(json.dumps({k: v for k, v in metrics.items() if k != "setup"}, indent=2, default=str))
        print(f"[lgp] wrote {', '.join(metrics['setup']['files'])} in {args.out}/", file=sys.stderr)
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="lgp",
        description="Physically consistent Lagrangian-GP robot models and momentum observers.",
    )
    sub = p.add_subparsers(dest="command", required=True)
    r = sub.add_parser(
        "reproduce",
        help="reproduce a figure or table of the paper",
        epilog=EPILOG_REPRODUCE,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    r.add_argument("names", nargs="*", help="experiment names (see --list)")
    r.add_argument("--out", default="results", help="output folder (default: results)")
    r.add_argument("--small", action="store_true", help="reduced problem size (CI smoke run)")
    r.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    r.add_argument("--list", action="store_true", help="list the experiments")
    r.set_defaults(func=_reproduce)
    return p


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except (ValueError, FileExistsError, FileNotFoundError) as exc:
        print(f"lgp {args.command}: error: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
