"""The README's blocks that commands write: everything between a `<!-- NAME:begin -->` and a
`<!-- NAME:end -->` line, replaced as a whole (`omnijax study --readme`, `python -m benchmarks --readme`,
`experiments/tune_benchmark.py --readme`), so that no number in them is typed by hand; `publish`
writes an experiment's table, figure and block together."""

from __future__ import annotations

from pathlib import Path

from omnijax.schema import ConfigError
from tuning import io


def markers(name: str) -> tuple[str, str]:
    """The begin and end lines of block `name`."""
    return f"<!-- {name}:begin -->", f"<!-- {name}:end -->"


def replace_block(readme, name: str, block: str) -> None:
    """Rewrite block `name` of the file `readme` with `block` (a ConfigError naming the markers
    if the file lacks them)."""
    begin, end = markers(name)
    readme = Path(readme)
    text = readme.read_text(encoding="utf-8")
    if begin not in text or end not in text:
        raise ConfigError(f"{readme} has no {name} block: add the lines {begin} and {end}")
    head, rest = text.split(begin, 1)
    _, tail = rest.split(end, 1)
    io.write_text(readme, head + begin + "\n\n" + block.strip() + "\n\n" + end + tail)


def publish(out, stem: str, table: str, fig, readme_path=None, block: str | None = None) -> int:
    """An experiment's rendered result: `out/<stem>.md` (the table), `out/<stem>.png` (the figure)
    and, where `readme_path` is given, the README's block `block` rewritten with the table, which
    is also printed. Returns 0, the command's exit status."""
    io.write_text(Path(out) / f"{stem}.md", table + "\n")
    io.save_figure(fig, Path(out) / f"{stem}.png")
    if readme_path:
        replace_block(readme_path, block or stem, table)
    print(table)
    return 0
