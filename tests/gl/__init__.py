"""Test-only GL harness shaders and helpers for the runtime-shader tests."""
