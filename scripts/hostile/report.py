"""results.json and summary.md."""

from __future__ import annotations

import json
from collections import Counter
from pathlib import Path

from core import OUTCOMES


def write(out: Path, results: list[dict], meta: dict) -> None:
    (out / "results.json").write_text(json.dumps({"meta": meta, "cases": results}, indent=1,
                                                 ensure_ascii=True))
    # commands may hold non-UTF-8 file names (surrogate escapes): written as \udcff
    (out / "summary.md").write_text(summary(results, meta), errors="backslashreplace")


def _esc(s) -> str:
    return str(s).replace("|", "\\|").replace("\n", " ")[:400]


def summary(results: list[dict], meta: dict) -> str:
    groups = sorted({r["group"] for r in results}, key=lambda g: min(
        i for i, r in enumerate(results) if r["group"] == g))
    count = Counter((r["group"], r["outcome"]) for r in results)
    lines = ["# Hostile run", "",
             f"{len(results)} cases, {meta.get('seconds', 0):.0f} s, branch {meta.get('branch')} "
             f"at {meta.get('commit', '')[:10]}; per-case timeout {meta.get('timeout')} s "
             f"(10 s where a FIFO is read, 20-30 s for devices and 1 GiB files); full disk: {meta.get('disk')}.", "",
             "| group | " + " | ".join(OUTCOMES) + " | total |",
             "|---|" + "---|" * (len(OUTCOMES) + 1)]
    for g in groups:
        row = [count[(g, o)] for o in OUTCOMES]
        lines.append(f"| {g} | " + " | ".join(str(n) if n else "" for n in row)
                     + f" | {sum(row)} |")
    tot = [sum(count[(g, o)] for g in groups) for o in OUTCOMES]
    lines.append("| **all** | " + " | ".join(f"**{n}**" for n in tot) + f" | **{sum(tot)}** |")
    for title, pick in (
            ("Cases that are neither ok nor a clear error",
             lambda r: r["outcome"] not in ("ok", "clear error")),
            ("Clear errors with a remark (message, refusal of a valid input, failed rerun)",
             lambda r: r["outcome"] == "clear error" and r.get("flags"))):
        lines += ["", f"## {title}", ""]
        for o in OUTCOMES:
            sel = [r for r in results if pick(r) and r["outcome"] == o]
            if not sel:
                continue
            lines += [f"### {o} ({len(sel)})", ""]
            for r in sel:
                lines.append(f"* `{r['id']}` ({r['group']}): `{_esc(r['command'])}`  ")
                lines.append(f"  {_esc(r.get('detail') or '')}"
                             + (f" — first line: `{_esc(r['first_line'])}`"
                                if r.get("first_line") else ""))
    return "\n".join(lines) + "\n"
