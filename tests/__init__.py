"""sb3-tad's tests (a package, so shared modules such as ``tests.toy_envs`` are imported by name)."""
