"""The README's performance table from criterion's results: the median of
every bench under ``target/criterion`` (after ``cargo bench -p
physalpaca-benches``), one row per bench, with its kernel paths side by
side where it has them, and the ratio of each path to the portable one.

    python benches/criterion_table.py [--target-dir target]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

PATHS = ("portable", "avx2", "avx512")


def medians(target: Path, window_s: float) -> dict[str, float]:
    """Bench name -> median (µs), from criterion's `benchmark.json` files
    written within `window_s` of the newest (the latest run; older results
    of benches since renamed stay on disk)."""
    out = {}
    found = list((target / "criterion").glob("**/new/benchmark.json"))
    newest = max((b.stat().st_mtime for b in found), default=0.0)
    for bench in found:
        if bench.stat().st_mtime < newest - window_s:
            continue
        name = json.loads(bench.read_text())["full_id"]
        est = json.loads((bench.parent / "estimates.json").read_text())
        out[name] = est["median"]["point_estimate"] / 1e3
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--target-dir", type=Path, default=Path(__file__).resolve().parents[1] / "target")
    ap.add_argument("--window", type=float, default=1800, help="seconds before the newest result that count as the same run")
    args = ap.parse_args()
    m = medians(args.target_dir, args.window)
    if not m:
        raise SystemExit(f"no criterion results under {args.target_dir}/criterion: run `cargo bench -p physalpaca-benches`")
    rows: dict[str, dict[str, float]] = {}
    for name, t in sorted(m.items()):
        base, _, last = name.rpartition("/")
        if last in PATHS:
            rows.setdefault(base, {})[last] = t
        else:
            rows.setdefault(name, {})["auto"] = t
    print("| bench | " + " | ".join(PATHS) + " | default (auto) |")
    print("|---|" + "---:|" * (len(PATHS) + 1))
    for name, cells in rows.items():
        port = cells.get("portable")
        def cell(p: str) -> str:
            if p not in cells:
                return "–"
            ratio = f" ({port / cells[p]:.2f}×)" if port and p != "portable" else ""
            return f"{cells[p]:.2f} µs{ratio}"
        print(f"| `{name}` | " + " | ".join(cell(p) for p in PATHS) + f" | {cell('auto')} |")


if __name__ == "__main__":
    main()
