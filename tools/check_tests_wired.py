"""Fail when a Rust integration test in tests/ is not wired into a crate's Cargo.toml.

The integration tests live in the top-level tests/ directory and are attached to their
crate by `[[test]]` entries (cargo discovers tests only under each crate's own tests/).
This check makes a new file that is not attached fail `make lint` instead of silently not
running."""

import pathlib
import re
import sys

root = pathlib.Path(__file__).resolve().parent.parent
wired = set()
for manifest in (root / "crates").glob("*/Cargo.toml"):
    wired |= {
        pathlib.Path(p).name for p in re.findall(r'path\s*=\s*"\.\./\.\./tests/([^"]+\.rs)"', manifest.read_text())
    }
files = {p.name for p in (root / "tests").glob("*.rs")}
missing = sorted(files - wired)
if missing:
    print(f"tests not wired into any crate's Cargo.toml [[test]]: {', '.join(missing)}", file=sys.stderr)
    sys.exit(1)
print(f"{len(files)} Rust integration test files, all wired")
