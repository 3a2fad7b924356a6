"""Benchmark of object storage (``schemas.storage``) against a plain file copy (prints figures; not a test).

Run: ``python bench/storage.py [--mb 64] [--files 8] [--repeats 3]``. Starts moto's S3-compatible server
on loopback (``moto[server]``, the dev extra), writes ``--files`` files of random bytes (``--mb`` in
all) and measures, best of ``--repeats``:

1. a plain local copy (``shutil.copyfile``) of the tree, the reference;
2. upload (``upload_file``) and download (``download_file``) of the tree to and from the server;
3. the read-back of the tree (``remote_sha256``, what ``acq push`` does after each upload);
4. staging the tree as an input (``staged_input``) on a cold cache, and again on the warm cache.

Loopback has no network in it: the figures bound the suite's own cost (hashing, the S3 client, the
server), not a lab's link. Prints a Markdown table of MB/s and each figure's ratio to the plain copy.
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from schemas.storage import download_file, parse_location, remote_sha256, staged_input, upload_file


def _best(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return min(times)


def _server():
    import logging

    import boto3
    from moto.server import ThreadedMotoServer

    logging.getLogger("werkzeug").setLevel(logging.WARNING)
    server = ThreadedMotoServer(ip_address="127.0.0.1", port=0, verbose=False)
    server.start()
    host, port = server.get_host_and_port()
    boto3.client("s3", endpoint_url=f"http://{host}:{port}", aws_access_key_id="bench", aws_secret_access_key="bench",
                 region_name="us-east-1").create_bucket(Bucket="bench")
    return server, f"s3://bench:bench@bench/tree?endpoint_override={host}:{port}&scheme=http&region=us-east-1"


def storage_rates(mb: float = 64, files: int = 8, repeats: int = 3) -> list[dict]:
    """Rates [MB/s] of each transfer of ``files`` files (``mb`` MB in all) and their ratio to a plain copy.

    Returns one dict per row: ``what``, ``seconds`` (best of ``repeats``), ``mb_s``, ``ratio``.
    """
    server, url = _server()
    loc = parse_location(url)
    with tempfile.TemporaryDirectory() as tmp:
        src, dst = Path(tmp) / "src", Path(tmp) / "dst"
        src.mkdir()
        size = int(mb * 1e6 / files)
        names = [f"f{i:03d}.bin" for i in range(files)]
        for name in names:
            (src / name).write_bytes(os.urandom(size))
        total_mb = size * files / 1e6

        def copy():
            dst.mkdir(exist_ok=True)
            for name in names:
                shutil.copyfile(src / name, dst / name)

        def cold_stage():
            shutil.rmtree(Path(tmp) / "cache", ignore_errors=True)
            with staged_input(url, Path(tmp) / "cache"):
                pass

        def warm_stage():
            with staged_input(url, Path(tmp) / "cache"):
                pass

        rows = [("plain file copy (shutil.copyfile)", copy),
                ("upload to S3 (upload_file)", lambda: [upload_file(src / n, loc, n) for n in names]),
                ("download from S3 (download_file)", lambda: [download_file(loc, n, dst / n) for n in names]),
                ("read back + SHA-256 (remote_sha256)", lambda: [remote_sha256(loc, n) for n in names]),
                ("stage input, cold cache (staged_input)", cold_stage),
                ("stage input, warm cache (nothing moves)", warm_stage)]
        out = []
        for what, fn in rows:
            seconds = _best(fn, repeats)
            out.append({"what": what, "seconds": seconds, "mb_s": total_mb / seconds})
    server.stop()
    for row in out:
        row["ratio"] = row["mb_s"] / out[0]["mb_s"]
    return out


def markdown(rows: list[dict], mb: float, files: int) -> str:
    lines = [f"{files} files, {mb:g} MB in all, loopback moto S3 server", "",
             "| transfer | best time [s] | MB/s | x plain copy |", "|---|---|---|---|"]
    lines += [f"| {r['what']} | {r['seconds']:.3f} | {r['mb_s']:.0f} | {r['ratio']:.3f} |" for r in rows]
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mb", type=float, default=64)
    ap.add_argument("--files", type=int, default=8)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    print(markdown(storage_rates(args.mb, args.files, args.repeats), args.mb, args.files))


if __name__ == "__main__":
    main()
