"""The report's peer-check section (report/peer_checks.py): each seed's score is the mean of its
last 5 evaluations, the difference gets Welch's interval only with 2 seeds a side, the checks at
the evidence's settings read as one family (Holm; TOST at ±3 with Bonferroni), and a file that
is not a peer check is one clear error."""

from __future__ import annotations

import pytest
from peer_check_fakes import peer_json, write_check

from domain_pipe.core.errors import UserError
from domain_pipe.report.peer_checks import (
    PEER_DIR,
    comparison,
    comparisons,
    peer_checks,
    peer_section,
    read_peer_check,
)


def test_scores_are_the_last_five_evaluations_and_welch_needs_two_seeds_a_side(tmp_path) -> None:
    check = read_peer_check(
        write_check(tmp_path, peer_json([20.0, 22.0, 24.0], [10.0, 11.0, 12.0]))
    )
    assert check.ours == {0: 20.0, 1: 22.0, 2: 24.0} and check.kit == {0: 10.0, 1: 11.0, 2: 12.0}
    c = comparison(check)
    assert c["difference"] == pytest.approx(11.0) and c["reads"] == "ours ahead"
    assert c["interval_95"] == pytest.approx([11.0 - 4.155, 11.0 + 4.155], abs=0.01)

    close = comparison(
        read_peer_check(write_check(tmp_path, peer_json([20.0, 30.0], [24.0, 27.0])))
    )
    assert (
        close["reads"] == "not shown different"
        and close["interval_95"][0] < 0 < close["interval_95"][1]
    )

    one = comparison(read_peer_check(write_check(tmp_path, peer_json([20.0], [16.0]))))
    assert one["interval_95"] is None and one["difference"] == pytest.approx(4.0)
    assert one["reads"].startswith("one seed a side")


def test_the_section_has_a_row_per_check_and_copies_its_figure(tmp_path) -> None:
    first, second = tmp_path / "b1", tmp_path / "b2"
    write_check(first, peer_json([20.0, 22.0], [16.0, 17.0]))
    (first / PEER_DIR / "mopo-hopper-medium-replay.png").write_bytes(b"png")
    write_check(second, peer_json([1.0, 1.0], [1.0, 1.0]))  # the same name: the first counts
    write_check(second, peer_json([30.0], [25.0], behaviour=None), "mopo-halfcheetah")
    checks = peer_checks([first, second])
    assert [c.name for c in checks] == ["mopo-hopper-medium-replay", "mopo-halfcheetah"]
    out = tmp_path / "out"
    out.mkdir()
    text, numbers = peer_section(checks, out)
    rows = [line for line in text.splitlines() if line.startswith("| MOPO")]
    assert rows[0].startswith(
        "| MOPO | Kit's suggested | hopper-medium-replay (10.8) | 7000 steps, eval every 1000"
    )
    assert "| 21.0 ± 1.4 (2) | 16.5 ± 0.7 (2) (Kit e3ce697) | +4.5 [" in rows[0]
    assert "(?)" in rows[1]
    assert rows[1].endswith("one seed a side: a size of effect, no interval (alone) |")
    assert (out / "peer-mopo-hopper-medium-replay.png").read_bytes() == b"png"
    assert "![peer-mopo-hopper-medium-replay.png]" in text and "peer-mopo-halfcheetah" not in text
    assert [n["name"] for n in numbers] == [c.name for c in checks]


def _evidence(bundle, ours, kit, name):
    data = peer_json(ours, kit) | {"settings": "evidence"}
    return read_peer_check(write_check(bundle, data, name))


def test_evidence_checks_are_one_family_and_equality_needs_tost_inside_the_margin(tmp_path) -> None:
    """Alone, ours [20, 22, 24] vs Kit [16, 17, 18] is ahead (Welch p about 0.02); in a family
    of 3 whose other p-values are large it misses Holm's 0.05/3 and is "not shown different".
    [10.0, 10.2, 9.8] vs [10.1, 9.9, 10.0]: the 90 % interval lies inside ±3, equal alone and
    under Bonferroni over 3 (the 1 − 0.1/3 interval is about ±0.6); [10, 14, 12] vs [11, 9, 13]
    alone (90 %: about [−2.4, +4.4]) is not shown equal."""
    ahead = _evidence(tmp_path, [20.0, 22.0, 24.0], [16.0, 17.0, 18.0], "a")
    same = _evidence(tmp_path, [10.0, 10.2, 9.8], [10.1, 9.9, 10.0], "b")
    wide = _evidence(tmp_path, [10.0, 14.0, 12.0], [11.0, 9.0, 13.0], "c")
    kit_data = peer_json([20.0, 22.0, 24.0], [16.0, 17.0, 18.0])
    kit_settings = read_peer_check(write_check(tmp_path, kit_data, "d"))
    assert [c.in_family for c in (ahead, same, wide, kit_settings)] == [True, True, True, False]
    assert comparison(ahead)["reads"] == "ours ahead"
    family = comparisons([ahead, same, wide, kit_settings])
    assert [c["reads"] for c in family] == [
        "not shown different", "equal within ±3", "not shown different", "ours ahead",
    ]  # fmt: skip
    assert [c["family_size"] for c in family] == [3, 3, 3, 1]
    assert comparisons([ahead, same])[0]["reads"] == "not shown different"  # p 0.02 > 0.05/2
    assert comparisons([ahead])[0]["reads"] == "ours ahead"
    one_seed = _evidence(tmp_path, [20.0], [16.0, 17.0], "e")
    assert not one_seed.in_family and comparisons([one_seed, ahead])[1]["reads"] == "ours ahead"


@pytest.mark.parametrize("content", ["not json", "{}", '{"algo": "mopo"}', "[]"])
def test_a_file_that_is_no_peer_check_is_one_line(tmp_path, content) -> None:
    path = tmp_path / PEER_DIR / "x.json"
    path.parent.mkdir(parents=True)
    path.write_text(content)
    with pytest.raises(UserError, match=r"x\.json: not a peer-check JSON") as e:
        peer_checks([tmp_path])
    assert "\n" not in str(e.value)
