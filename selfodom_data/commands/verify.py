"""``selfodom-data verify SHARDS [--quick] [--json F]``: every store and chunk against the index and format.

Exit status: 0 clean, 1 problems found (a table lists each with the command that repairs it), 2 when
SHARDS is not a directory. Reads only; a build or label run may go on beside it.
"""

from __future__ import annotations

import json
from pathlib import Path

import typer

from selfodom_data.cli import app, fail

COLUMNS = [("store", "store"), ("array", "array"), ("frames", "frames"), ("what", "problem")]
COLUMNS += [("repair", "repair")]


@app.command("verify")
def verify_cmd(
    shards: Path = typer.Argument(..., help="SHARDS root (with index.json)."),
    quick: bool = typer.Option(
        False, "--quick", help="Metadata, every shard index and a sample of frames per array."
    ),
    sample: int = typer.Option(8, "--sample", min=1, help="--quick: random frames checked per array."),
    json_out: Path = typer.Option(None, "--json", help="Also write the result as JSON."),
    progress: bool = typer.Option(True, "--progress/--no-progress"),
) -> None:
    """Check every store against index.json and the shard format: arrays, shapes, dtypes, the labels
    group, and every chunk read, checksummed (format 3) and decoded."""
    from tqdm import tqdm

    from selfodom_data.build.progress import print_summary
    from selfodom_data.shards import ShardError
    from selfodom_data.shards.verify import verify_shards

    bar = None

    def start(total: int) -> None:
        nonlocal bar
        if progress:
            bar = tqdm(total=total, desc=f"verify {shards}", unit="chunk", leave=False)

    def tick(n: int) -> None:
        if bar is not None:
            bar.update(n)

    try:
        res = verify_shards(shards, quick=quick, sample=sample, start=start, tick=tick)
    except ShardError as e:
        fail(str(e), code=2)
        return
    finally:
        if bar is not None:
            bar.close()
    if json_out is not None:
        json_out.write_text(json.dumps(res.to_json(), indent=1) + "\n")
    what = "quick check" if quick else "full check"
    head = (
        f"verify {shards} ({what}): {len(res.stores)} stores, {res.chunks} chunks read "
        f"({res.checksummed} with a checksum)"
    )
    if res.clean:
        typer.echo(f"{head}: clean")
        for n in res.notes:
            typer.echo(f"  note: {n}")
        return
    rows = [p.__dict__ for p in res.problems]
    print_summary(rows, COLUMNS, title=f"{head}: {len(res.problems)} problems", notes=res.notes)
    raise typer.Exit(1)
