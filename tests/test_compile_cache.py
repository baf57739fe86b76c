"""The compiled kernels' cache is keyed by every source they are built from: an edit to an
effect's hooks (which numba's own cache never sees, as they live in another file than the
kernel) is a fresh compile, not the old machine code."""

from __future__ import annotations

import numba

from fesloop.leg import compile_cache


def test_the_cache_directory_is_named_after_the_kernels_sources(tmp_path):
    assert numba.config.CACHE_DIR == str(compile_cache.configure())
    names = {path.name for path in compile_cache.KERNEL_SOURCES}
    assert {"integrator.py", "equations.py", "hooks.py", "joint_friction.py", "feedforward.py", "joint.py"} <= names
    assert all(path.is_file() for path in compile_cache.KERNEL_SOURCES)
    copies = []
    for path in compile_cache.KERNEL_SOURCES:
        copy = tmp_path / path.parent.name / path.name
        copy.parent.mkdir(exist_ok=True)
        copy.write_bytes(path.read_bytes())
        copies.append(copy)
    same = compile_cache.sources_digest(copies)
    assert same == compile_cache.sources_digest()
    friction = next(c for c in copies if c.name == "joint_friction.py")
    friction.write_text(friction.read_text() + "\n# an edited effect\n")
    assert compile_cache.sources_digest(copies) != same
