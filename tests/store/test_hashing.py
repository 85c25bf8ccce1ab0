"""Key material hashing (docs/design.md §3): canonical JSON, file digests, AST-normalised code
fingerprints."""

from __future__ import annotations

import hashlib
import math

import pytest

from domain_pipe.store.hashing import (
    KEY_LENGTH,
    canonical_json,
    code_fingerprint,
    digest_json,
    file_sha256,
    normalised_source_digest,
)

# --------------------------------------------------------------------------- canonical JSON


def test_canonical_json_is_key_order_independent() -> None:
    a = {"b": 1, "a": {"y": [1, 2], "x": "s"}, "c": None}
    b = {"c": None, "a": {"x": "s", "y": [1, 2]}, "b": 1}
    assert canonical_json(a) == canonical_json(b) == '{"a":{"x":"s","y":[1,2]},"b":1,"c":null}'
    assert digest_json(a) == digest_json(b)
    assert len(digest_json(a)) == KEY_LENGTH


def test_digest_json_distinguishes_values_types_and_list_order() -> None:
    base = {"params": {"bins": 40}}
    assert digest_json(base) != digest_json({"params": {"bins": 20}})
    assert digest_json(base) != digest_json({"params": {"bins": "40"}})
    assert digest_json([1, 2]) != digest_json([2, 1])


def test_canonical_json_refuses_nan() -> None:
    with pytest.raises(ValueError):
        canonical_json({"x": math.nan})


def test_file_sha256_matches_hashlib(tmp_path) -> None:
    data = bytes(range(256)) * 5000  # > one read chunk
    path = tmp_path / "blob.bin"
    path.write_bytes(data)
    assert file_sha256(path) == hashlib.sha256(data).hexdigest()
    assert file_sha256(path, chunk=7) == hashlib.sha256(data).hexdigest()


# --------------------------------------------------------------------------- normalised source

SOURCE = '''\
"""Module docstring."""
import math


class Thing:
    """Class docstring."""

    def area(self, r):
        """Method docstring."""
        return math.pi * r ** 2  # area of a disc


def total(xs, start=0):
    return sum(xs, start)
'''

SAME_CODE = '''\
"""A rewritten module docstring,
over two lines."""
# a new comment
import math
class Thing:
    """Another class docstring."""
    def area(self,r):
        # comment inside
        return (math.pi
                * r**2)
def total(xs,
          start = 0):
    """A docstring added to a function that had none."""
    return sum(xs,start)
'''


def test_normalised_digest_ignores_comments_docstrings_and_formatting() -> None:
    assert normalised_source_digest(SOURCE) == normalised_source_digest(SAME_CODE)


@pytest.mark.parametrize(
    "old, new",
    [
        ("math.pi * r ** 2", "math.pi * r ** 3"),  # a constant
        ("math.pi * r ** 2", "math.pi + r ** 2"),  # an operator
        ("start=0", "start=1"),  # a default
        ("sum(xs, start)", "sum(xs, start) - 0"),  # an extra expression
        ("def total(xs", "def totals(xs"),  # a name
        ("    return sum", "    x = 'not a docstring'\n    return sum"),  # a string that is code
    ],
)
def test_normalised_digest_sees_code_changes(old: str, new: str) -> None:
    assert old in SOURCE
    assert normalised_source_digest(SOURCE) != normalised_source_digest(SOURCE.replace(old, new))


# --------------------------------------------------------------------------- code fingerprint


def _fingerprint_package(tmp_package):
    pkg = tmp_package()
    pkg.write("__init__.py", "import numpy  # the top-level __init__ carries no stage logic\n")
    pkg.write(
        "root.py",
        """\
        import json
        import os.path
        import numpy as np
        import yaml
        from . import helper

        def run():
            return helper.f(np.zeros(1)), json.dumps(os.path.sep), yaml
        """,
    )
    pkg.write(
        "helper.py",
        """\
        import numpy
        from .sub.deep import g

        def f(x):
            return g(x) + 1
        """,
    )
    pkg.write("sub/__init__.py", "")
    pkg.write(
        "sub/deep.py",
        """\
        import gymnasium

        def g(x):
            return x * 2
        """,
    )
    pkg.write("unused.py", "X = 1\n")
    return pkg


def test_code_fingerprint_follows_project_imports_transitively(tmp_package) -> None:
    pkg = _fingerprint_package(tmp_package)
    fp = code_fingerprint(f"{pkg.name}.root", pkg.name)
    # root -> helper (relative) -> sub.deep (relative, two hops away); nothing else
    assert sorted(fp) == [f"{pkg.name}.helper", f"{pkg.name}.root", f"{pkg.name}.sub.deep"]
    assert fp[f"{pkg.name}.sub.deep"] == normalised_source_digest(
        pkg.path("sub/deep.py").read_text()
    )


def test_code_fingerprint_ignores_third_party_and_excluded_modules(tmp_package) -> None:
    pkg = _fingerprint_package(tmp_package)
    fp = code_fingerprint(f"{pkg.name}.root", pkg.name)
    for third_party in ("numpy", "yaml", "json", "os", "os.path", "gymnasium"):
        assert third_party not in fp
    assert all(name.startswith(pkg.name + ".") for name in fp)
    fp_excl = code_fingerprint(f"{pkg.name}.root", pkg.name, exclude=(f"{pkg.name}.sub",))
    assert sorted(fp_excl) == [f"{pkg.name}.helper", f"{pkg.name}.root"]


def test_code_fingerprint_changes_with_a_deep_code_edit_only(tmp_package) -> None:
    pkg = _fingerprint_package(tmp_package)
    root = f"{pkg.name}.root"
    before = code_fingerprint(root, pkg.name)
    pkg.edit(
        "sub/deep.py", "def g(x):", "def g(x):\n    # a comment, and a docstring:\n    '''doc'''"
    )
    assert code_fingerprint(root, pkg.name) == before
    pkg.edit("sub/deep.py", "x * 2", "x * 3")
    after = code_fingerprint(root, pkg.name)
    assert after[f"{pkg.name}.sub.deep"] != before[f"{pkg.name}.sub.deep"]
    assert {k: v for k, v in after.items() if not k.endswith(".deep")} == {
        k: v for k, v in before.items() if not k.endswith(".deep")
    }


def test_real_stage_fingerprint_covers_its_project_code_and_not_the_store() -> None:
    fp = code_fingerprint(
        "domain_pipe.stages.make_dataset_toy",
        "domain_pipe",
        exclude=("domain_pipe.store", "domain_pipe.cli"),
    )
    assert {
        "domain_pipe.stages.make_dataset_toy",
        "domain_pipe.data.toy",
        "domain_pipe.data.d4rl",
        "domain_pipe.data.batch",
    } <= set(fp)  # data.batch only via toy/d4rl's relative imports
    assert not any(m.startswith(("domain_pipe.store", "domain_pipe.cli")) for m in fp)
    assert "domain_pipe" not in fp
    assert all(m.startswith("domain_pipe.") for m in fp)
