"""Replace a generated block of README.md (between <!-- NAME:start --> and <!-- NAME:end -->),
so the numbers the README shows always come from the last run of a script."""
import os

README = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "README.md")


def update(name, text):
    start, end = f"<!-- {name}:start -->", f"<!-- {name}:end -->"
    with open(README) as f:
        doc = f.read()
    if start not in doc or end not in doc:
        raise SystemExit(f"README.md has no {start} ... {end} block")
    head, rest = doc.split(start, 1)
    _, tail = rest.split(end, 1)
    with open(README, "w") as f:
        f.write(f"{head}{start}\n{text.strip()}\n{end}{tail}")
