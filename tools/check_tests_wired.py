"""Fail when a Rust integration test in tests/ is not wired into a crate's Cargo.toml.

The integration tests live in the top-level tests/ directory. A crate attaches a file by a
`[[test]]` entry (cargo discovers tests only under each crate's own tests/); fp-core
attaches one root, tests/fp_core.rs, which declares the other files as modules
(`mod name;`), so that they build as one binary. This check makes a new file that is
neither attached nor declared fail `make lint` instead of silently not running.

It also fails when a crate whose library or binary is built without a test harness
(`test = false` in its Cargo.toml, to spare `cargo test` linking an empty one) holds a
`#[test]` in its sources: that test would never run."""

import pathlib
import re
import sys
import tomllib

root = pathlib.Path(__file__).resolve().parent.parent
tests = root / "tests"
wired = set()
for manifest in (root / "crates").glob("*/Cargo.toml"):
    wired |= {
        pathlib.Path(p).name for p in re.findall(r'path\s*=\s*"\.\./\.\./tests/([^"]+\.rs)"', manifest.read_text())
    }
# Modules declared by an attached root (`mod name;` at the start of a line).
for name in list(wired):
    text = (tests / name).read_text() if (tests / name).exists() else ""
    wired |= {f"{m}.rs" for m in re.findall(r"^mod\s+([a-z_0-9]+)\s*;", text, re.M)}
files = {p.name for p in tests.glob("*.rs")}
missing = sorted(files - wired)
if missing:
    print(
        f"tests neither wired into a crate's Cargo.toml [[test]] nor declared by one: {', '.join(missing)}",
        file=sys.stderr,
    )
    sys.exit(1)
# Crates that opt out of the unit-test harness must not hold unit tests.
unrun = []
for manifest in (root / "crates").glob("*/Cargo.toml"):
    crate = tomllib.loads(manifest.read_text())
    targets = [crate.get("lib", {})] + crate.get("bin", [])
    if any(t.get("test", True) is False for t in targets):
        for src in sorted((manifest.parent / "src").rglob("*.rs")):
            if re.search(r"#\[(test|cfg\(test\))\]", src.read_text()):
                unrun.append(str(src.relative_to(root)))
if unrun:
    print(
        f"unit tests in a crate built with `test = false` (they would never run): {', '.join(unrun)}; "
        "remove `test = false` from its Cargo.toml or move them to tests/",
        file=sys.stderr,
    )
    sys.exit(1)
print(f"{len(files)} Rust integration test files, all wired; no unit tests in crates without a harness")
