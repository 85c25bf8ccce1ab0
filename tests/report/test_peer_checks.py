"""The report's peer-check section (report/peer_checks.py): each seed's score is the mean of its
last 5 evaluations, the difference gets Welch's interval only with 2 seeds a side, and a file
that is not a peer check is one clear error."""

from __future__ import annotations

import pytest
from peer_check_fakes import peer_json, write_check

from domain_pipe.core.errors import UserError
from domain_pipe.report.peer_checks import (
    PEER_DIR,
    comparison,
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
        close["reads"] == "inconclusive" and close["interval_95"][0] < 0 < close["interval_95"][1]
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
    assert rows[0].startswith("| MOPO | hopper-medium-replay (10.8) | 7000 steps, eval every 1000")
    assert "| 21.0 ± 1.4 (2) | 16.5 ± 0.7 (2) (Kit e3ce697) | +4.5 [" in rows[0]
    assert "(?)" in rows[1] and rows[1].endswith("one seed a side: a size of effect, no interval |")
    assert (out / "peer-mopo-hopper-medium-replay.png").read_bytes() == b"png"
    assert "![peer-mopo-hopper-medium-replay.png]" in text and "peer-mopo-halfcheetah" not in text
    assert [n["name"] for n in numbers] == [c.name for c in checks]


@pytest.mark.parametrize("content", ["not json", "{}", '{"algo": "mopo"}', "[]"])
def test_a_file_that_is_no_peer_check_is_one_line(tmp_path, content) -> None:
    path = tmp_path / PEER_DIR / "x.json"
    path.parent.mkdir(parents=True)
    path.write_text(content)
    with pytest.raises(UserError, match=r"x\.json: not a peer-check JSON") as e:
        peer_checks([tmp_path])
    assert "\n" not in str(e.value)
