"""Benchmarks. Every timing uses the one harness, `ldvrl_runtime.timing`, and the one result format."""
