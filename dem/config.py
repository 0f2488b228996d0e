"""Numeric thresholds of the DEM engine, in one place, each with where it comes from."""

# Time step ---------------------------------------------------------------------------
#: Default step as a fraction of the single-contact critical step of a damped
#: oscillator under symplectic Euler, dt_crit = (2/w)(sqrt(1+z^2) - z). A disc in a dense
#: packing has ~4 contacts acting together (stiffness and damping add up), so the
#: usable step is a fraction of the one-contact bound; 0.3 reproduces the paper's
#: converged 0.2 us for its constants (one-contact bound 0.65 us for a 5 mm pair).
DT_SAFETY = 0.3

# Neighbour lists ---------------------------------------------------------------------
#: Verlet skin as a fraction of the smallest disc radius: 0.4 r_min keeps candidate
#: lists short (~1.5x the contacts in a dense packing) and rebuilds every few hundred
#: steps at quasi-static rates.
SKIN_FRACTION = 0.4

# Blow-up detection --------------------------------------------------------------------
#: A disc moving more than this fraction of the smallest radius in one step means the
#: integration has failed (contacts are resolved over ~10-100 steps when stable).
BLOWUP_STEP_FRACTION = 0.05

# Energy balance ----------------------------------------------------------------------
#: Relative energy-balance error above which a run warns (logging.warning). The paper
#: chose its step by checking energy conservation; 1% is well above the error of a
#: converged step (~0.1%) and well below that of an unstable one.
ENERGY_WARN_REL = 0.01
#: Energy throughput (J/m) below which the relative error is reported as 0: a run that has
#: moved nothing has no meaningful relative error (a 5 mm rod at 1 mm/s carries 3e-8 J/m).
ENERGY_MIN_SCALE = 1e-15

# Threads -----------------------------------------------------------------------------
#: Two-thread runs split the rows in chunks of balanced pair counts; below this many
#: discs a second thread costs more in synchronisation than it gains.
MIN_DISCS_PER_THREAD = 200
#: Work of one disc-wall candidate in units of one candidate pair, for balancing the rows
#: of two threads: on the 563-rod default specimen the wall loop took ~37 ns per candidate
#: and the pair loop ~11 ns per candidate pair (each timed alone, one thread; measured
#: before the per-contact energy booking made the pair loop faster: 3 and 5 gave about the
#: same two-thread speed at N = 600 after it, 42-44 M particle-steps/s). With the edge
#: frames of Dec 2026 the wall loop takes ~22 ns per candidate; 2 and 3 gave the same
#: speed within this machine's run-to-run spread (43-45 M at N = 600).
WALL_CANDIDATE_COST = 3.0
#: Padding rows (of 3 float64) after each thread's body-force buffer, 144 bytes: adjacent
#: buffers shared a cache line that bounced between the cores at every wall contact.
#: ``python -m dem.bench --n 600 --threads 2``, three runs each (with 9-column rows, 2 rows
#: of padding): 15.5-15.8 us per step padded, 17.3-17.4 us (and one run at 23.9) unpadded.
BODY_FORCE_PAD = 6
#: Busy-wait iterations of an idle OpenMP (libgomp) thread before it sleeps, set as
#: GOMP_SPINCOUNT unless the environment sets it. A two-thread step meets at one barrier;
#: on a shared 2-core machine libgomp's default (300000, milliseconds of spinning) let
#: the waiting thread hold a core the other one needed: at a load average of ~3.5, N =
#: 2500 ran at 3-4 M particle-steps/s with the default and 8-13 M with 3000-30000;
#: with the cores free, 30000 and the default both gave 41-43 M. Passive waiting (0)
#: halved the free-core rate.
OMP_SPIN_COUNT = 30000
#: Spins (x86 ``pause``, ~40 ns each here) a thread waits for the others at the start of a
#: multi-threaded run (~5 s) before the run falls back to one thread. The threads of a
#: parallel region start within microseconds; this only guards against a thread pool
#: that runs the threads' iterations one after the other, which would deadlock a barrier.
RENDEZVOUS_SPINS = 1 << 27
