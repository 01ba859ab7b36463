"""The picking layout's viewports: pixel <-> plane mapping, zoom about a point, pan, and the texture cut."""

from __future__ import annotations

import numpy as np

from planner3d.viewer.viewport import fitted_viewport


def test_fit_shows_the_whole_image_and_the_mapping_round_trips():
    v = fitted_viewport((1280, 1024), 1000.0, 800)
    corners = np.array([[-0.5, -0.5], [1279.5, 1023.5]])
    np.testing.assert_allclose(v.local_from_pixel(corners), [[-500, -400], [500, 400]])
    px = np.array([[10.3, 700.9], [640.0, 2.0]])
    np.testing.assert_allclose(v.pixel_from_local(v.local_from_pixel(px)), px)
    assert v.texture_size == (800, 640)


def test_zoom_keeps_the_pixel_under_the_pointer_and_pan_moves_with_the_drag():
    v = fitted_viewport((1280, 1024), 1000.0, 800)
    about = np.array([[300.0, 200.0]])
    z = v.zoomed(4.0, about[0])
    np.testing.assert_allclose(z.local_from_pixel(about), v.local_from_pixel(about), atol=1e-9)
    assert z.zoom == 4.0 and v.zoomed(100.0).zoom == 16.0 and v.zoomed(0.1).zoom == 1.0
    p = z.panned([50.0, -20.0])
    np.testing.assert_allclose(p.local_from_pixel(about) - z.local_from_pixel(about), [[50.0, -20.0]], atol=1e-9)
    assert z.fit() == v


def test_the_texture_shows_each_pixel_where_the_mapping_says():
    image = np.zeros((1024, 1280), np.uint8)
    image[600:604, 900:904] = 255  # a bright 4 x 4 square centred on pixel (901.5, 601.5)
    for zoom in (1.0, 3.0, 8.0):
        v = fitted_viewport((1280, 1024), 1000.0, 800).zoomed(zoom, (880.0, 590.0))
        texture = v.texture(image)[:, :, 0].astype(float)
        tw, th = v.texture_size
        ys, xs = np.mgrid[0:th, 0:tw]
        centre_texel = np.array([(xs * texture).sum(), (ys * texture).sum()]) / texture.sum()
        local = (centre_texel + 0.5) / np.array([tw, th]) * np.array(v.plane_size) - np.array(v.plane_size) / 2
        np.testing.assert_allclose(v.pixel_from_local(local[np.newaxis])[0], [901.5, 601.5], atol=0.6 / zoom + 0.05)
