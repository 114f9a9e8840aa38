"""Lines that mention ``Any`` per 1,000 lines of Python, per distribution (issue 31, "Typing").

``python scripts/count_any.py`` prints a table: the core (``topofield/``), the service
(``service/topofield_service/``) and the clients (``clients/topofield_client/``); ``--files``
adds the ten files of each with the most such lines. A line counts once however many ``Any``
it holds; comments and docstrings count too (they are rare and cheap to tell apart by eye).
"""

from __future__ import annotations

import argparse
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
DISTRIBUTIONS = {
    "topofield (core)": ROOT / "topofield",
    "topofield-service": ROOT / "service" / "topofield_service",
    "topofield-client": ROOT / "clients" / "topofield_client",
}
_ANY = re.compile(r"\bAny\b")


def count(path: Path) -> tuple[int, int]:
    """(lines, lines mentioning ``Any``) of one Python file."""
    lines = path.read_text(encoding="utf-8").splitlines()
    return len(lines), sum(1 for line in lines if _ANY.search(line))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--files", action="store_true", help="list the top ten files of each")
    args = parser.parse_args(argv)
    print(f"| {'distribution':<20} | {'lines':>7} | {'Any lines':>9} | {'per 1,000':>9} |")
    print(f"|{'-' * 22}|{'-' * 9}|{'-' * 11}|{'-' * 11}|")
    per_file: dict[str, list[tuple[int, int, str]]] = {}
    for name, folder in DISTRIBUTIONS.items():
        total = anys = 0
        rows = per_file.setdefault(name, [])
        for path in sorted(folder.rglob("*.py")):
            n, a = count(path)
            total += n
            anys += a
            rows.append((a, n, str(path.relative_to(ROOT))))
        rate = 1000 * anys / total if total else 0.0
        print(f"| {name:<20} | {total:>7} | {anys:>9} | {rate:>9.1f} |")
    if args.files:
        for name, rows in per_file.items():
            print(f"\n{name}:")
            for a, n, rel in sorted(rows, reverse=True)[:10]:
                print(f"  {a:>4} Any lines / {n:>5} lines  {rel}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
