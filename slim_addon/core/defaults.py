"""Every user-facing default, once. The CLI, the Blender properties and
preferences, the scripting API and the core's own option classes all import
these; nothing else writes their values.

Tolerances and resolutions are fractions of the bounding-box diagonal, so one
default serves a 5 cm figurine and a 50 m facade alike."""

# Fit: the largest scan-to-surface distance the fitter aims for. 1e-3 of the
# diagonal is below the noise of most consumer scans' meshes and keeps the
# bunny at ~5,000 nodes (docs/benchmarks.md).
FIT_TOLERANCE = 1e-3
FIT_MAX_DEGREE = 3  # the paper's highest degree (cubic); 1 and 2 give plainer surfaces

# Polygonize: the lattice cell edge. 1/128 of the diagonal puts vertices
# ~0.4% of the model apart, fine enough for a full-frame render of the
# whole model and ~10x fewer lattice points than 1/256.
MESH_RESOLUTION = 1.0 / 128  # the CLI and Blender's Convert to Mesh alike

# Level of detail (viewport, `render --lod`): a node is drawn instead of its
# children once its fit error projects below LOD_ERROR_PIXELS, or with the
# 'radius' criterion once its support does below LOD_RADIUS_PIXELS. What each
# threshold costs in depth and normals is measured by `make bench` (docs/LOD.md)
# (tests/test_lod.py bounds the default).
LOD_ERROR_PIXELS = 0.1
LOD_RADIUS_PIXELS = 3.0
# ... and only where its normals stay within LOD_NORMAL_DEGREES of the
# leaves' it replaces (core/lod/shading.py): a pixel is then off by more
# than 2 degrees only where blending strays between the sampled points.
# None in LodSettings (or `render --lod-normal-degrees 180`) drops the bound.
LOD_NORMAL_DEGREES = 1.5
# ... and only where it costs the GPU passes no more than its leaves
# (core/lod/cost.py): coarse nodes are larger and more often cubic, so
# without this a cut could be slower than drawing every leaf.
LOD_WEIGH_COST = True

# Shading of the add-on's own renders (CPU reference, GPU passes, viewport).
SHADING = "studio"
BASE_COLOR = (0.80, 0.80, 0.82)  # a light, slightly cool grey, like Blender's default material

# Render geometry (F12 / farms, core/mesh/render_mesh.py): the polygonizer's
# lattice cell for the lean render mesh, as a fraction of the diagonal. The
# edge collapse then holds the mesh to 0.1 cell of the surface, which at
# 1/128 is below the fit's own tolerance (FIT_TOLERANCE) at the 99th
# percentile on the bunny, with fewer triangles than its scan (docs/benchmarks.md,
# "Render mesh"; docs/POLYGONIZE.md, "Lean render mesh").
RENDER_RESOLUTION = 1.0 / 128

# Crop SLIM: the side of the cube put at the 3D cursor, in scene units
# (the default cube's size, the dialog changes it).
CROP_BOX_SIZE = 2.0
