"""``rvm2 kb FILE``: check a knowledge-base file (the paper's base, or any strategy's memory) and print its statistics."""

from __future__ import annotations

import argparse

from tools.cli import options
from tools.cli.common import add_json_option, print_json


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``rvm2 kb``."""
    p = sub.add_parser("kb", description="Verify a knowledge base (format, version, checksums, values) and print how many "
                       "support points hold data and how often they were updated. Reads only: it takes no lock and "
                       "works while a session is learning into the file.")
    p.add_argument("file", metavar="FILE", help="the knowledge base or memory file (.rvm2kb, or a former .json)")
    p.add_argument("--top", type=options.number(int, ge=0, le=options.MAX_COUNT), default=5, help="list the most updated support points (default 5)")
    add_json_option(p, "the file's statistics")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from kb.knowledge_base import KnowledgeBase
    from kb.strategies import make_memory
    from kb.strategies._file import strategy_of

    name = strategy_of(args.file)
    if name is not None:  # another strategy's memory: its own statistics
        memory = make_memory(name, image_size=(512, 512), path=args.file)  # a corrupt file raises a clear error
        try:
            if args.json:
                print_json({"file": str(args.file), "strategy": name, "stats": memory.stats()})
                return 0
            print(f"{args.file}: memory of strategy {name!r}")
            for key, value in memory.stats().items():
                print(f"  {key}: {value}")
        finally:
            memory.close()
        return 0
    kb = KnowledgeBase.load(args.file)  # a corrupt or foreign file raises a clear error
    s = kb.stats()
    g = kb.grid
    top = [int(n) for n in np.argsort(-kb.updates)[: args.top] if kb.updates[n] > 0]
    if args.json:
        print_json({"file": str(args.file), "strategy": "paper", "grid_constant_px": g.grid_constant,
                    "image_size": list(g.image_size), "grid_shape": list(g.shape), "support_points": g.size,
                    "update_rule": kb.update_rule,
                    "file_state": kb.file.state.describe() if kb.file is not None and kb.file.state is not None else None,
                    "stats": s,
                    "top": [{"point": n, "coordinates": [int(x) for x in g.coordinates(n)], "updates": int(kb.updates[n]),
                             "control_deg": [float(c) for c in kb.control[n][:3]]} for n in top]})
        return 0
    print(f"{args.file}: grid constant {g.grid_constant:g} px over {g.image_size[0]}x{g.image_size[1]} images, "
          f"{g.size} support points ({'x'.join(map(str, g.shape))}), update rule {kb.update_rule!r}")
    if kb.file is not None and kb.file.state is not None:
        print(f"  file: {kb.file.state.describe()}")
    print(f"  holding data: {s['filled']} ({s['fill_fraction']:.1%}); with a Jacobian: {s['with_jacobian']}; with a vertical velocity: {s['with_vertical']}")
    print(f"  grasps learned: {s['grasps_learned']}; eq. (6) updates: {s['updates_total']} in all, {s['updates_mean_filled']:.1f} per filled point, at most {s['updates_max']}")
    for n in top:
        c = kb.control[n]
        print(f"  point {n} at {tuple(int(x) for x in g.coordinates(n))}: {kb.updates[n]} updates, C = ({c[0]:+.1f}, {c[1]:+.1f}, {c[2]:+.1f}) deg")
    return 0
