"""The committed generated protobuf code must match proto/ (regenerate with `make proto`)."""

from pathlib import Path

from services.common import protogen


def test_generated_code_is_up_to_date(tmp_path: Path):
    fresh = {p.relative_to(tmp_path): p.read_text() for p in protogen.generate(tmp_path)}
    assert fresh, "no proto files were compiled"
    for relative, text in fresh.items():
        committed = protogen.OUT_DIR / relative
        assert committed.exists(), f"{committed} is missing: run `make proto`"
        assert committed.read_text() == text, f"{committed} is stale: run `make proto`"
