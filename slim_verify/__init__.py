"""Verification apparatus, not product: truth oracles and case builders for
the stability suite (stability), analytic shapes and synthetic models
(shapes, synthetic) and the file-format fuzzer (fuzz, fuzz_cases).

Tests, bench and the CLI's `stability` and `demo` commands import it; the
extension zip leaves it out (blender_manifest.toml, tests/test_extension.py)."""
