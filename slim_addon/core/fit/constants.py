"""Every tuning constant of the fitter, once, each with the reason for it.

Lengths are in the normalized frame (unit bounding-box diagonal) or, where
said, in tolerances, radii or point spacings.  The user-facing defaults
(tolerance, maximum degree) live in core/defaults.py, not here."""

# ------------------------------------------------------------ preparation
OUTLIER_MIN_POINTS = 50  # smaller scans keep every point: too few to tell clusters from sparse data
OUTLIER_NEIGHBOURS = 8  # the k-nearest graph whose far edges are cut to find outlier clusters
OUTLIER_CUT = 10.0  # edges longer than this x the median 8th-neighbour distance are cut
OUTLIER_CLUSTER_POINTS = 5  # a cluster smaller than this (or than OUTLIER_CLUSTER_FRACTION) is noise
OUTLIER_CLUSTER_FRACTION = 0.001  # ... or than this fraction of the scan
OUTLIER_LISTED = 20  # the fit report locates this many outlier clusters, largest first (a count for the rest)
SPACING_NEIGHBOUR = 8  # the local point spacing is the distance to this neighbour: robust to pairs
REORIENT_DISAGREEMENT = 0.02  # given normals with more neighbour pairs opposed than this are re-oriented
INSIDE_OUT_FRACTION = 0.9  # given normals pointing at the middle this often are flipped (file inside out)
BEND_NEIGHBOURS = 8  # neighbours a cloud's curvature (bend, spread, roughness) is estimated from
COLLINEAR_RATIO = 1e-12  # second / largest variance below this: the points span no surface

# ------------------------------------------------------------ local fits
NORMAL_WEIGHT = 0.1  # weight of grad g = n against g = 0: normals orient, values place
CURVATURE_WEIGHT = 0.03  # weight of n^T Hess g n = 0: keeps second sheets away without bending the fit
RIDGE = 1e-4  # times the mean squared monomial, on non-linear terms: tames near-degenerate quadrics
TRUNCATION = 1e-10  # eigenvalues below this x the largest are dropped: minimum-norm answers
MIN_POINTS = {1: 3, 2: 8, 3: 16}  # points a degree needs before its fit counts (about 1.5x its unknowns)
MAX_FIT_POINTS = 3000  # larger neighbourhoods are subsampled evenly: the fit does not improve, the cost does
BUCKET_PAIRS = 150_000  # padded (node, point) pairs solved in one batch: bounds the temporaries
BUCKET_GROWTH = 1.3  # nodes whose point counts differ by less than this factor share a bucket

# ------------------------------------------------------------ octree supports
MORTON_DEPTH = 20  # octree levels the Morton codes resolve (2^-20 of the box: below float noise)
RADIUS_FACTOR = 1.25  # support radius = this x the farthest point of the cell from its centroid
MIN_CELL_RADIUS = 0.5  # ... and at least this x the cell size, so neighbouring supports overlap
GROWTH = 1.25  # supports holding too few points grow by this factor ...
MAX_GROWTH_STEPS = 12  # ... at most this many times (~14x)
SPHERE_MIN_POINTS = 8  # points a support must hold (FitOptions.min_points' default)

# ------------------------------------------------------------ small supports
SMALL_SUPPORT_POINTS = (6, 4, 3, 2, 1)  # k-nearest supports tried for leaves still over tolerance
SMALL_SUPPORT_MIN_POINTS = {1: 1, 2: 6, 3: 12}  # there, one point's tangent plane is a valid fit
SUPPORT_MARGIN = 1.05  # a support this x past the farthest point it must hold keeps that point inside

# ------------------------------------------------------------ coverage (surface stays on the data)
COVERAGE_FACTOR = 1.5  # zero-set samples must lie within this x tolerance of the data
COVERAGE_SPACING = 1.0  # ... plus this x the local point spacing (8th neighbour; point clouds)
# Point clouds (slab_ratio): a sample may lie off the surface a nearby point implies by this x tolerance ...
COVERAGE_OFF = 2.0
COVERAGE_SLOPE = 0.1  # ... + this x its distance along it (the normal's error) ...
COVERAGE_ROUGHNESS = 0.5  # ... + this x the scatter of the point's neighbours off that surface (noise)
COVERAGE_CANDIDATES = 4  # nearest points a cloud's coverage sample is compared with
# Meshes: a triangle's allowance grows by its sag, how far a smooth surface
# through its corners bows off the flat face (MESH_SAG x edge x the turn of
# the normals along it: a circular arc's sagitta).  Without it, a coarse
# mesh's fit (edges of many tolerances) fails coverage between vertices,
# its leaves shrink and the surface shows pinholes (feline, 5K vertices).
MESH_SAG = 0.125
MESH_SAG_MAX_TURN = 1.5707963267948966  # radians: past a right angle (a crease) the arc's estimate means nothing
MESH_SAG_MAX = 1.0  # tolerances at most (and none at borders): invented flaps stay within the bar's 3 tol
COVERAGE_REACH = 2.0  # searches look this x the largest allowance far; farther counts as off the data
BRIDGE_PROBE = 0.5  # a gap's far side is looked for this x the reach beyond the sample
# Zero-set samples per node: a larger zero set needs more against the same
# allowance.  A node whose radius in tolerances is below SIZES[j] (and not
# below SIZES[j-1]) gets COUNTS[j] seeds; one past the last size, COUNTS[-1].
COVERAGE_SEED_SIZES = (4.0, 8.0, 16.0)
COVERAGE_SEED_COUNTS = (24, 48, 96, 192)
SEED_INNER_RADIUS2 = 0.9  # inner seeds lie within |u|^2 < this: the shell seeds cover the rest
SEED_SHELL_RHO = 0.995  # shell seeds' radius: just inside the support, where surfaces leave the data
# Zero-set samples: Newton projection (core/model/projection.py) from the seeds.
ZERO_SET_STEPS = 6  # Newton steps: seeds start within a radius, convergence is quadratic
ZERO_SET_MAX_STEP = 0.5  # radii per step at most: keeps far seeds from jumping across the ball
ZERO_SET_TOLERANCE = 1e-6  # converged within this x |grad g| (radii): far below any tolerance
ZERO_SET_MIN_GRADIENT = 1e-9  # a flatter g has no meaningful zero set there
RIM_STEPS = 8  # Newton steps along the support's sphere onto the zero set's rim curve
RIM_MAX_STEP = 0.25  # radii per step at most there: the curve is short, seeds must not skip across it
OWN_CANDIDATES = 128  # own points tried first per coverage sample (settle most samples cheaply)
SAMPLE_BATCH = 100_000  # zero-set samples checked at once: bounds memory
# Samples the own points leave are gathered over batches and seed sets and measured against the
# scan in one search (each search costs ~3 ms a call, on top of its rows); ~60 bytes held each.
MEASURE_BATCH = 1_000_000
OWN_PAIR_BATCH = 2_000_000  # (sample, own point) pairs compared at once: bounds memory
RING_PAIRS = 100_000  # (sample, triangle) pairs of one-ring distances at once: temporaries stay in cache

# ------------------------------------------------------------ repair (after the octree)
SHRINK_ROUNDS = 6  # shrink / re-check rounds for leaves drawing surface off the data
SHRINK_MARGIN = 0.97  # a leaf shrinks to this x its covered radius: just inside the first miss
MIN_SHRINK = 0.05  # never by more than to this x its radius in one round
SHRUNK_SEEDS = 192  # denser samples re-check shrunk leaves (their zero set's new rim was unseen)
PATCH_RHO = 0.9  # after shrinking, points no leaf holds within this x its radius get their own leaf
# Leaves whose support grown by BOUNDARY_REACH holds a vertex of a mesh's
# hole or border also get their zero set's rim curve (at RIM_RHO) sampled
# every RIM_SPACING tolerances: over a hole a leaf's surface is drawn alone
# and is farthest off the data at its support's rim, where the ball's
# seeds (~0.5 radius apart there) miss flaps a few tolerances wide
# (bunny: 3.8 tol at 256 x 256).
BOUNDARY_REACH = 1.5
RIM_RHO = 0.995
RIM_SPACING = 2.0
RIM_SEEDS = (8, 1024)  # fewest and most rim samples per leaf
# Gaps between supports on a mesh's faces (closure.py).  A face point
# inside no leaf's support shrunk to GAP_RHO is a gap: near a support's rim
# the weight (1 - rho^2)^2 is ~0 and a ray there finds no leaf's surface.
GAP_RHO = 0.9
GAP_SPACING = 0.5  # face samples this x the smallest support at the face's corners apart
GAP_THIN = 0.5  # one new leaf per cell of this x the median leaf radius per round (the next round sees what is left)
GAP_SUPPORT_POINTS = (16, 10, 6, 4, 3, 2, 1)  # k-nearest supports tried for them, largest within tolerance first
GAP_MAX_DIVISIONS = 8  # at most this many samples along a face's longest edge
# Faces whose longest edge is at most GAP_SPACING x the smallest support
# at their corners (cut into one piece: one sample) lie well inside their
# corners' supports and are not sampled: on a fine mesh they are nearly all faces
# (horse: 89K of 97K, 33 of its 4,369 gap samples; moai: 1 pinhole pixel
# more, 143 gap leaves fewer).
GAP_MIN_DIVISIONS = 2
GAP_BATCH = 50_000  # face samples checked at once: bounds the (sample, leaf) pairs
GAP_ROUNDS = 4  # rounds of new leaves on the gaps left
# New leaves tried per round at most, x the leaves there are: bounds the
# stage's time and nodes where nearly every face is a gap (a mesh far too
# coarse for the tolerance: a 162-vertex bumpy sphere at 1e-3 took 120 s
# for 15K gap samples).
GAP_BUDGET = 0.5
