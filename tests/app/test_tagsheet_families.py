"""The tag sheet prints any family: each printed tag decodes, upright, and its tag edge measures ``size``."""

from __future__ import annotations

import argparse

import cv2
import numpy as np
import pytest

from app.commands import tags as tags_cmd
from app.tagsheet import TagSheetError, parse_ids, render
from fusion.detect import DetectorOptions, TagDetector


@pytest.mark.parametrize("family,ids", [("tag16h5", [0, 13, 29]), ("tagCircle21h7", [2, 37]),
                                        ("tagStandard41h12", [5, 2114])])
def test_printed_family_decodes_at_its_size(tmp_path, family, ids):
    dpi, size_m = 150, 0.04
    files = render(ids, size_m, tmp_path / "t.png", dpi=dpi, family=family)
    det = TagDetector(DetectorOptions(family=family, min_decision_margin=0.0))
    found = []
    for f in files:
        for d in det.detect(cv2.imread(str(f), cv2.IMREAD_GRAYSCALE)):
            found.append(d.id)
            tl, tr, br, bl = d.corners_px
            assert tl[0] < tr[0] and tl[1] < bl[1]  # upright: TL at the top left of the page
            edge_px = np.mean([np.linalg.norm(tr - tl), np.linalg.norm(br - bl)])
            assert edge_px == pytest.approx(size_m / 0.0254 * dpi, abs=2.0)
    assert sorted(found) == ids


def test_ids_follow_the_family():
    with pytest.raises(TagSheetError, match="tag16h5 ids are 0..29"):
        parse_ids("28-30", "tag16h5")
    assert parse_ids("65534", "tagCircle49h12") == [65534]


def test_command_takes_the_family(tmp_path, capsys):
    p = argparse.ArgumentParser()
    tags_cmd.add_arguments(p)
    rc = tags_cmd.run(p.parse_args(["--ids", "0-2", "--size", "0.05", "--family", "tag25h9",
                                    "--out", str(tmp_path / "x.pdf")]))
    assert rc == 0 and "3 tag25h9 tags" in capsys.readouterr().out
    rc = tags_cmd.run(p.parse_args(["--ids", "35", "--size", "0.05", "--family", "tag25h9",
                                    "--out", str(tmp_path / "y.pdf")]))
    assert rc == 2 and not (tmp_path / "y.pdf").exists()
