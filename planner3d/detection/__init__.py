"""Finding things in the X-ray images (thesis Sections 4.3.4, 6.1.1-6.1.2, 6.2): the pure core.

``viewing_circle`` (the circular field), ``spheres`` (sphere blobs and their sub-pixel centres, and
the thesis's Canny baseline), ``correspondence`` (blobs to the object file's spheres),
``wrist_markers`` (M1-M4 in the target images), ``snap`` (a click to the feature under it),
``epipolar_match`` (a pick's correspondence along its epipolar curve).
"""
