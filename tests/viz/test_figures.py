"""The figures of record: complete (every panel labelled) and showing what they claim."""

import pytest

from eshpc.study.experiments import camera_images
from eshpc.viz.figures import FIGURES

from tests.helpers import labelled


@pytest.mark.slow
def test_pushes_figure_and_camera_images(pushes):
    fig = FIGURES["line_with_pushes"](pushes)
    labelled(fig)
    imgs = camera_images(pushes.flights["es-hpc-mpc"].record, [0.5, 2.1])
    assert imgs[0].shape == (180, 320) and 0 <= imgs[0].min() < 0.5  # the dark payload disk is in the image
