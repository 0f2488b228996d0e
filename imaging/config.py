"""Numeric thresholds and tolerances of the imaging stage, in one place.

Every number is in units of the rod radius (``_r``), of pixels (``_px``), or of the
flattened grey level (0 = gap, 1 = face), and says where it comes from.  One set of
values serves every scale from ~20 to ~100 px/cm and the real photos; change them here,
not in the code.
"""

# --- grey image ---------------------------------------------------------------------
#: channels tried for the face image; the one with the best Otsu separability wins
#: (the PeGS2 discs are bright in the red channel only, aluminium faces in all).
GREY_CANDIDATES = ("lum", "R", "G", "B", "max")

# --- background flattening ---------------------------------------------------------
#: tile size of the local face/gap level estimate, in largest-rod radii: a tile must
#: hold several faces and gaps (dense packings: ~80 % faces) yet follow vignetting.
FLAT_TILE_R = 5.0
#: percentile taken as the face level within a tile (faces cover ~60-85 % of a tile,
#: so the 70th percentile lies on faces while ignoring bright specks and highlights).
FLAT_FACE_PCT = 70.0
#: percentile taken as the gap level (gaps are >= ~10 % of a tile's area)
FLAT_GAP_PCT = 3.0
#: tiles whose face-gap contrast is below this fraction of the median tile contrast
#: are empty (background, plate, frame) and take their levels from valid neighbours
FLAT_MIN_CONTRAST_FRAC = 0.35
#: a photo whose global grey range (99th - 1st percentile) is below this is blank
BLANK_RANGE = 0.04

# --- segmentation and seeds ------------------------------------------------------------
#: faces vs gaps on the flattened image (half-way between the two levels)
FACE_THRESHOLD = 0.5
#: seeds: distance-transform maxima below this fraction of the smallest expected radius
#: are gap noise or face slivers, not rods
SEED_MIN_DT_R = 0.35
#: absolute lower bound of a seed's distance-transform value [px] (free sizes)
SEED_MIN_DT_PX = 2.5
#: a seed suppresses weaker seeds closer than this fraction of its DT value
SEED_NMS_R = 0.9
#: closing radius that bridges thin dark lines inside small faces, in small radii
#: (the renderer's line is 0.14 r wide; contact lines between rims stay open)
SEED_CLOSE_R = 0.07
#: dark specks enclosed in faces with an area below this (in small radii^2) are filled;
#: the void between three touching discs has 0.16 r^2, so true gaps are kept
SEED_FILL_AREA_R2 = 0.08
#: holes whose largest inscribed circle is narrower than this (in small radii) would be
#: filled as painted lines; 0 = off: at 30 px/cm the voids between touching small rods
#: are as narrow as a large rod's marker, and the fit copes with displaced seeds
SEED_FILL_THIN_R = 0.0
#: coarse seed set for large rods (used where r_max > SEED_COARSE_MIN_RATIO r_small):
#: closing radius and smallest DT value in largest radii; computed on a mask subsampled
#: so that a large radius spans >= SEED_COARSE_PX_PER_CELL cells
SEED_COARSE_MIN_RATIO = 1.4
SEED_COARSE_PX_PER_CELL = 20.0
SEED_COARSE_CLOSE_R = 0.1
SEED_COARSE_MIN_DT_R = 0.5
#: threshold of the third seed set (faces ~1, frame and plate ~0.6 after flattening)
SEED_HIGH_THRESHOLD = 0.8
#: extra (coarse, high-threshold) seeds inside a face already fitted with at least this
#: quality are skipped
SEED_COARSE_SKIP_QUALITY = 0.6
#: distance-transform maxima above this many largest radii are frame or plate, not rods
SEED_MAX_DT_R = 1.6

# --- sub-pixel circle fit ---------------------------------------------------------------
#: rays per rod (5 degree spacing: >= 1 ray per 2 px of perimeter at 80 px/cm)
N_RAYS = 72
#: samples per ray
N_SAMPLES = 48
#: radial search window of the first pass, in units of the seed radius
SEARCH_FIRST_R = (0.3, 2.4)
#: search window of the middle refinement passes, in units of the fitted radius
SEARCH_REFINE_R = (0.7, 1.3)
#: the last refinement pass samples a band around the fitted edge of half-width
#: clip(REFINE_HALF_R * r, *REFINE_HALF_PX) [px] with N_SAMPLES_REFINE samples
#: (0.13-0.3 px spacing from small rods at 30 px/cm to large ones at 80 px/cm)
REFINE_HALF_R = 0.3
REFINE_HALF_PX = (2.5, 6.0)
N_SAMPLES_REFINE = 40
#: reweighting iterations of the robust circle fit
IRLS_ITER = 8
#: edge level of the refinement passes, as a fraction of the ray's own face level
#: (gap = 0); high on the face->rim step so that a lit chamfer moves it least
EDGE_LEVEL = 0.65
#: number of refinement passes (rays re-cast from the fitted centre, normal to the edge)
N_REFINE = 2
#: Gaussian pre-smoothing of the flattened image before ray sampling [px]
#: (reduces pixel noise in the edge location; the radius bias it adds is corrected)
RAY_SMOOTH_SIGMA_PX = 0.8
#: Tukey biweight constant in units of the robust residual scale
TUKEY_C = 3.5
#: floor of the robust residual scale [px] (avoids zero weights on clean edges)
RESID_SCALE_FLOOR_PX = 0.08
#: fits keep a rod only if at least this fraction of its rays is an inlier
MIN_INLIER_FRAC = 0.45
#: a fit whose inlier edge points scatter by more than this fraction of its radius is
#: not a circle (plate, frame); real textured rods scatter by 1-2 %
MAX_RMS_R = 0.04
#: ... but never below this [px] (pixel noise on small rods at low scale)
MAX_RMS_PX = 0.8
#: reference residual RMS [px] in the quality score q = inliers * 1 / (1 + (rms/ref)^2)
QUALITY_RMS_REF_PX = 0.6
#: two fits whose centres are closer than this fraction of the smaller radius are one rod
DUPLICATE_R = 0.6
#: two fits overlapping by more than this fraction of the smaller radius cannot both be
#: rods (contacts in a photo overlap by < ~0.05 r even with fit errors)
CONFLICT_OVERLAP_R = 0.25
#: free sizes with a known scale: the half-level edge lies inside the outline by the
#: dark chamfer; measured on renderer photos (rim 0.02 cm, blur 0.8 px) with
#: ``free_sizes=True``: -0.45, -1.08, -1.45 px at 30, 60, 80 px/cm, i.e. -0.015 to
#: -0.018 cm; the correction adds this width [cm] x scale.  Without a scale (the real
#: photos, no chamfer visible) nothing is added.
FREE_RADIUS_BIAS_CM = 0.017
#: a rod whose circle lies more than this fraction of its radius outside the photo is cut
EDGE_CUT_R = 0.25
#: this many rods cut by the photo's edges (so left out) make detection warn that the photo
#: cuts through the specimen (counted: a tight crop of the sample photo 1; cut 15 px into
#: its rods 89 against the 87 lost; the renderer photo at 30 px/cm cut so, 29 of its 76 lost)
EDGE_CUT_WARN_RODS = 3
#: a place among the fitted rods (inside the hull of their centres) where the face mask is
#: bright and uncovered over a disc of this fraction of the small radius looks like a rod
#: no circle was fitted to (the 12 sharp sample photos: none; blurred by 2.5 px, which loses
#: 7-28 rods from each: 4-17 such places, 127 for 207 lost rods in all)
UNFITTED_FACE_R = 0.5

# --- size estimate (free sizes or unknown scale) -------------------------------------------
#: fits of the first, size-agnostic pass that count for the size estimate (real rod
#: faces with speckle texture score 0.2-0.6)
ESTIMATE_MIN_QUALITY = 0.25
#: the smallest size hint is at least this fraction of the median fitted radius
ESTIMATE_SMALL_MEDIAN_FRAC = 0.5

# --- scale checks (a given px_per_cm) ---------------------------------------------------
#: with nominal sizes, a given scale is refused when some other scale (1/3 to 3x it) lets
#: clearly more of the round faces of a size-agnostic pass match the nominal sizes: fewer
#: than this fraction of that best count at the given scale. At half the true scale the
#: small rods pass for large ones and the large ones are lost (467 of 563 on the sample
#: case); at twice the true scale only the large pass for small ones (86 of 563)
SCALE_SIZES_MATCH_FRAC = 0.95
#: ... a check made (it costs a second detection pass) when a nominal class holds fewer than
#: this fraction of the classified rods, or more than the next fraction of the fits match
#: no class: at the true scale of the renderer photos (975 and 327 rods) and of the sample
#: case's four photos no fit is unmatched and the smaller class holds 17 %
SCALE_CHECK_CLASS_FRAC = 0.02
SCALE_CHECK_UNMATCHED_FRAC = 0.05
#: with nominal sizes, a given scale is refused when the touching neighbours overlap by more
#: than this fraction of the smallest radius (median): rods are rigid, so at the true
#: scale the median gap is the fit error (+0.005 mm on the sample case, 5 mm rods), at
#: 1.12x the true scale it is -0.56 mm
SCALE_MAX_MEDIAN_OVERLAP_R = 0.05
#: ... and warned about (not refused: a loose specimen has gaps) when the rods' nearest-
#: neighbour distances imply a scale more than this fraction above the given one
SCALE_APART_WARN = 0.05

# --- resolution ------------------------------------------------------------------------
#: the smallest rods must be at least this many px across: on renderer photos of 327 rods
#: (271 of 0.5 cm) every rod is found at 20 and 24 px/cm (10 and 12 px across), 319 at 18,
#: 261 at 16, 126 at 14, 61 at 12; on the sample photo scaled down from 40 px/cm, all 563
#: at 20 px/cm, 517 at 16, 309 at 14. Below it rods are lost without any other sign
MIN_ROD_DIAMETER_PX = 10.0
#: ... with free sizes, the measured diameter of the smallest class (of those holding 5 % of
#: the rods or more) must reach this: the half-level outline they are measured at lies inside
#: the rim (the 10 px rods of the sample photo at 20 px/cm measure 9.37 px, 8 px ones 7.65)
MIN_ROD_DIAMETER_FREE_PX = 9.0
MIN_CLASS_FRAC_FREE = 0.05

# --- size classes ----------------------------------------------------------------------
#: a rod belongs to a nominal class if |r / r_nominal - 1| is below this
CLASS_TOL = 0.12
#: radius bias of the edge fit searched for before classifying: the fitted edge lies
#: inside the outline by the chamfer + a fraction of the blur (measured on renderer
#: photos: 0.8-2.5 px at 30-80 px/cm), so the search runs from
#: -(CLASS_OFFSET_MAX_R * r_small + CLASS_OFFSET_MAX_PX) to +CLASS_OFFSET_POS_PX;
#: a wrong scale needs a far larger offset and is reported instead of being absorbed
CLASS_OFFSET_MAX_R = 0.1
CLASS_OFFSET_MAX_PX = 1.5
CLASS_OFFSET_POS_PX = 0.5
#: free sizes: sorted radii split into classes where consecutive radii differ by more
#: than this relative step (real Schneebeli rods: classes ~1.2-1.5x apart)
FREE_CLASS_GAP = 0.09

# --- specimen region ------------------------------------------------------------------
#: two rods are neighbours in the specimen graph if their gap is below this fraction of
#: the smaller radius (contacting rods have ~0 gap; photoelastic discs sit apart)
REGION_LINK_GAP_R = 0.8
#: a box wall is where at least this many rod outlines line up within WALL_TOL_R
WALL_MIN_SUPPORT = 4
WALL_TOL_R = 0.1
#: detections reaching beyond a wall by more than this (in small radii) are not rods
WALL_OUTSIDE_R = 0.3
#: ... and are dropped only if their face level is below this fraction of the median
#: (the frame and the plate are duller than rod faces; sheared lower-half rods are not)
WALL_DULL_FACE_FRAC = 0.85
#: the specimen is the union of graph components holding at least this fraction of rods
REGION_MIN_FRAC = 0.05

# --- sharpness ---------------------------------------------------------------------------
#: a photo is warned about as unsharp when the median rod has fewer than this fraction of
#: its edge rays agreeing with its fitted circle. Measured: sharp renderer photos at 20, 30
#: and 60 px/cm 0.86, 0.92, 0.96 and the sample photo 0.96, all rods found; blurred ones
#: that still find every rod 0.83-0.94; blurred ones that lose rods 0.59-0.79 (the sample
#: photo at a 2 px blur 0.75 and 1 rod lost, at 2.5 px 0.68 and 20 lost; 30 px/cm at 1.5 px
#: 0.76 and 2 lost); real photos of rods and discs 0.87-0.99
UNSHARP_INLIER_FRAC = 0.80

# --- camera tilt -------------------------------------------------------------------------
#: the floor is the line the lowest rods' outlines rest on: rods within this many small
#: radii of it support it (a straight-line fit through their lowest points)
TILT_FLOOR_TOL_R = 0.15
#: ... and at least this many, spanning at least this fraction of the specimen's width
TILT_MIN_SUPPORT = 8
TILT_MIN_SPAN = 0.5
#: the box frame is levelled when the floor's tilt in the photo is at least this [deg]: on
#: renderer photos turned by 0.3-3 deg the tilt is found to 0.015 deg, and an untilted
#: photo gives 0.008 deg (27 um over 20 cm), left as it is
TILT_MIN_DEG = 0.05
#: a larger tilt is not believed (no level floor line-up, e.g. a heap): warned, not applied
TILT_MAX_DEG = 10.0

# --- markers -------------------------------------------------------------------------------
#: radial band of the coarse search, in units of the radius (the renderer's line runs
#: from 0.10 to 0.82 r; hand-painted lines on real rods run through the face)
MARKER_BAND_R = (0.4, 0.8)
#: rings and angular bins of the coarse search
MARKER_N_RINGS = 8
MARKER_N_ANGLES = 360
#: band-pass of each ring's angular profile, a difference of Gaussians whose widths are
#: arc lengths max(px, fraction of r): passes the line, removes the highlight and the
#: shading.  Tuned on renderer photos at 30-80 px/cm for the widest margin between
#: marked and unmarked rods (score >= 5.9 marked, <= 4.4 unmarked, default camera)
MARKER_SMOOTH_PX, MARKER_SMOOTH_R = 0.25, 0.01
MARKER_BACKGROUND_PX, MARKER_BACKGROUND_R = 1.2, 0.06
#: the noise of the profile is measured farther than this from the dip [deg]
MARKER_EXCLUDE_DEG = 40.0
#: the marker score is this quantile over the rings of each ring's dip depth in robust
#: standard deviations (a line darkens all rings, a pit one or two)
MARKER_RING_QUANTILE = 0.25
#: a marker exists if its score exceeds this (see the band-pass numbers above)
MARKER_MIN_SNR = 5.0
#: a weaker dip (score >= MARKER_MIN_SNR_LINE) counts if it is a straight stripe: dark on
#: at least MARKER_LINE_COVERAGE of the rows, row centroids within MARKER_LINE_RESID_PX
#: of the fitted line (pits cover < 30 % of the rows)
MARKER_MIN_SNR_LINE = 3.5
MARKER_LINE_COVERAGE = 0.7
MARKER_LINE_RESID_PX = 0.4
#: refinement: rows along the line (from, to) in radii, rows and columns of the grid
MARKER_ALONG_R = (0.15, 0.85)
MARKER_ROWS = 24
MARKER_COLS = 33
#: half-width of the window across the line: max(px, fraction of r)
MARKER_HALF_WIDTH_PX = 2.5
MARKER_HALF_WIDTH_R = 0.2
#: refinement iterations (each re-centres the window on the refined line)
MARKER_REFINE_ITER = 2
#: weight of the free straight-line fit against the line forced through the centre
#: (their errors are partly opposite; 0.65 gave the lowest RMSE at 30 and 60 px/cm:
#: 1.04 / 0.31 deg for small rods against 1.47 / 0.43 with the free fit alone)
MARKER_FREE_WEIGHT = 0.65

# --- lens distortion from the box (imaging.calibrate.distortion_from_box) ---
#: a given lens (also none) is warned about when straightening the box's floor and walls
#: moves the rods by more than this [px] from where that lens puts them, and by more than
#: LENS_WARN_SIGMAS times the fit's own uncertainty there
LENS_WARN_SHIFT_PX = 0.5
LENS_WARN_SIGMAS = 5.0
