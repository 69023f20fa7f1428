"""Replace README.md's performance section with bench/README_performance.md (written by run.py).

Run by ``make bench`` after ``bench/run.py``, so the README's numbers are never hand-typed.
"""

from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
BEGIN, END = "<!-- performance:begin -->", "<!-- performance:end -->"


def main():
    src = ROOT / "bench" / "README_performance.md"
    readme = ROOT / "README.md"
    if not src.exists():
        print(f"== {src.relative_to(ROOT)} not found; README left as is")
        return
    text = readme.read_text()
    if BEGIN not in text or END not in text:
        raise SystemExit(f"README.md lacks the {BEGIN} ... {END} markers")
    head, rest = text.split(BEGIN, 1)
    _, tail = rest.split(END, 1)
    body = src.read_text().strip()
    readme.write_text(f"{head}{BEGIN}\n{body}\n{END}{tail}")
    print("== README.md performance section regenerated from bench/README_performance.md")


if __name__ == "__main__":
    main()
