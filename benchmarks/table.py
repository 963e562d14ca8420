"""Render the JSON of ``benchmarks/voxelize.py`` as the Markdown table of docs/benchmarks.md.

    python benchmarks/voxelize.py > vox.json && python benchmarks/table.py vox.json
"""

from __future__ import annotations

import json
import sys

COLUMNS = ("extraction", "intersection", "infill", "inversion", "fields", "store_write")


def rows(doc: dict) -> list[str]:
    head = ("| demo | R | grid | mode | intersect | interp | run setup s "
            "| s/frame (wall, incl. store) "
            "| compute (median) | " + " | ".join(c.replace("_", " ") for c in COLUMNS)
            + " | peak RSS MB | float16 B per inside voxel and field | parity defects |")
    out = [head, "|" + "---|" * (head.count("|") - 1)]
    order = {"heart": 0, "aorta": 1}
    results = sorted((r for r in doc["results"] if "error" not in r),
                     key=lambda r: (order.get(r["demo"], 9), -r["resolution"], r["interp"],
                                    r["intersect"], r["mode"]))
    for r in results:
        ph = r["phase_s_per_frame"]
        compute = r.get("compute_s_median",
                        sum(v for k, v in ph.items() if k != "store_write"))
        grid = "x".join(str(n) for n in r["grid"])
        out.append(f"| {r['demo']} | {r['resolution']} | {grid} | {r['mode']} | "
                   f"{r['intersect']} | {r['interp']} | {r.get('run_setup_s', 0.0):.2f} | "
                   f"{r.get('frame_wall_s_per_frame', r['wall_s_per_frame']):.3f} | "
                   f"{compute:.3f} | " + " | ".join(f"{ph.get(c, 0.0):.3f}" for c in COLUMNS)
                   + f" | {r['peak_rss_mb']:.0f} | {r['field_bytes_per_inside_voxel']:.2f} | "
                   f"{r['parity_defects']} |")
    for r in doc["results"]:
        if "error" in r:
            out.append(f"| {r['demo']} | {r['resolution']} | | {r['mode']} | {r['intersect']} "
                       f"| {r['interp']} | error: {' '.join(r['error'])} |")
    return out


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    with (open(argv[0]) if argv else sys.stdin) as fh:
        doc = json.load(fh)
    print("\n".join(rows(doc)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
