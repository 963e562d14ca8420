"""``igavox demo NAME``: build a built-in demo model and report or save it."""

from __future__ import annotations

from ..demos import DEMOS


def add_parser(sub) -> None:
    p = sub.add_parser("demo", help="build a built-in demo model (heart, aorta, cap, shapes)",
                       description="Build a deterministic demo model. Without -o it prints "
                       "the model's summary (as `igavox info`).\n\nDemos:\n"
                       + "\n".join(f"  {k:15s} {v[1]}" for k, v in DEMOS.items()))
    p.add_argument("name", choices=sorted(DEMOS), metavar="NAME",
                   help="one of: " + ", ".join(DEMOS))
    p.add_argument("-o", "--output", default=None, help="save the model as .igv")
    p.add_argument("--json", action="store_true")
    p.set_defaults(run=run)


def run(args) -> int:
    import json
    import sys

    from ..demos import build
    from ..info import format_summary, summarize
    from ..io import save
    model = build(args.name)
    if args.output:
        save(model, args.output)
        print(f"wrote {args.output}")
    s = summarize(model)
    if args.json:
        json.dump(s.to_dict(), sys.stdout, indent=1)
        print()
    else:
        print(format_summary(s))
    return 0
