"""Grow and prune a consistent set of loop closures at the optimum it produces (``--robust pcm``).

PCM's clique (:mod:`slam.backend.pcm`) is a seed: a pairwise test cannot refute a false closure
whose own covariance is loose, nor keep every true pair where the odometry's first-order
propagation is poor.  :func:`consensus` settles the set on the map itself: the closures that fit
the optimum of odometry and the set, and, for those kept, the innovation of each suspect against
the optimum without it.  Only gtsam and numpy are imported at load (``slam optimize`` loads this).
"""

from __future__ import annotations

from collections.abc import Callable
from functools import partial

import gtsam
import numpy as np

from slam.backend.g2o import PoseGraph, build_graph, gtsam_pose, levenberg_marquardt, residual_chi2
from slam.backend.innovation import SPARSE_COVARIANCE_MAX, innovations
from slam.backend.robust import family_bound

#: the closures outside a settled set heard by one probe (:func:`_probe`), those of smallest residual
PROBE_SCREEN = 200

#: a probe's LM iterations at most (:func:`_probe`): where the closures outside agree it converges in
#: about this many (torus3D: 5); where they are nearly all false it goes on for 30 (intel) and finds
#: few; with one, smallGrid3D's probes stopped short and its growth kept 32 % of the true closures
PROBE_ITERATIONS = 5


def common_closure_noise(pg: PoseGraph) -> PoseGraph:
    """``pg`` with every loop closure's information replaced by the median closure's (by the
    log-determinant of its information matrix); odometry untouched.

    What PCM decides on.  A closure's stated covariance is part of what can be wrong: a false
    closure stated loose (unit information, as in the robust back ends' benchmarks) fits
    anything within its own sigma, so no test at the covariances as stated refutes it, yet it
    bends the map; and every shared file states covariances 2-1000x looser than its errors, so
    the map's own stated uncertainty leaves room for that bend (``docs/results/robust.md``).  One
    noise model for all closures judges each by how far it is from the map, not by how much it
    admits not to know.  The median closure is a true one while the true closures are more than
    half; the final optimization gives each kept closure its own covariance again, so the answer
    on a clean graph is the plain optimum.
    """
    loops = pg.loop_closures
    if not len(loops):
        return pg
    information = pg.information.copy()
    logdet = np.linalg.slogdet(information[loops])[1]
    information[loops] = information[loops][np.argsort(logdet, kind="stable")[len(loops) // 2]]
    noise = gtsam.noiseModel.Gaussian.Information(information[loops[0]])
    between = gtsam.BetweenFactorPose3 if pg.is3d else gtsam.BetweenFactorPose2
    graph = gtsam.NonlinearFactorGraph()
    closure = ~pg.odometry
    for k in range(len(pg.edges)):
        if closure[k]:
            a, b = pg.edges[k].tolist()
            graph.add(between(a, b, gtsam_pose(pg.is3d, pg.measurements[k]), noise))
        else:
            graph.add(pg.graph.at(k))
    return PoseGraph(
        pg.path, pg.is3d, graph, pg.initial, pg.keys, pg.edges, pg.odometry, pg.measurements, information
    )


def consensus(
    pg: PoseGraph,
    seed: np.ndarray,
    values: gtsam.Values,
    bound: float,
    max_iterations: int = 100,
    suspects: int = 3,
    outlier_ratio: float | None = 5.0,
    admit: bool = False,
    gate_start: bool = False,
    growth_iterations: int = 1,
    reinitialize: Callable[[np.ndarray], gtsam.Values] | None = None,
    probe: bool = True,
    excluded: np.ndarray | None = None,
) -> tuple[np.ndarray, gtsam.Values, int]:
    """The closures that agree with the optimum they produce, grown from the PCM clique ``seed``;
    the kept closures, the optimum, the LM iterations spent.

    ``values`` is the start (an initialization over odometry and ``seed``); ``bound`` the
    chi-square bound on a closure's squared Mahalanobis residual; ``excluded``: closures (edge
    indices) refuted beforehand, which never join (those the pairwise test puts in no consistent
    pair, :func:`slam.backend.pcm.unsupported`).

    Start (with ``gate_start``, for seeds that hold many false closures, as the adjoint test's
    do on graphs with loose covariances): the seed's closures that misfit the start already go
    (their residual above ``bound``), except those joining two odometry chains, whose residual
    there is only as good as the start placed the chains, and unless the seed's median closure
    misfits it: most of a clique is true, and a start most true closures misfit is too far from
    the optimum to judge any.  A false closure that passed the pairwise test by the looseness of
    its own covariance has a large residual wherever the true ones agree, and each one kept in an
    optimization makes its linear solves denser (random pairs of poses).  A true closure that
    alone holds part of the map may misfit the start too, and the optimum without it: whenever
    the growth settles, those dropped at the start whose *innovation* there is within ``bound``
    come back (:func:`_admissible`).

    Grow: optimize odometry and the kept closures, then keep exactly the closures (any, not only the
    seed's) whose residual is within ``bound`` there; repeat until the set stops changing.  Each
    round brings back the true closures the seed or the start left out, and the map they straighten
    lets more fit in the next.  While the set changes, and in the first round, a round's map is
    ``growth_iterations`` LM iterations from the last (a set that will change again needs no
    converged optimum; on a 10,000-pose grid the set grew by a few closures a round for some 30
    rounds, and LM through a seed's false closures, which leave at the first rounds, took 100
    iterations on parking-garage); once it stops changing, LM converges and the set is looked at
    again, so the set returned fits its converged optimum as before.  With ``admit``, the closures
    outside whose *innovation* (below) is within the bound join too (:func:`_admissible`): it
    rescues a seed too small to hold the map together, but a random false closure with a loose
    covariance has a small innovation too, so it is off by default.  Whenever the set settles on
    fewer than half the closures, it is missing true ones: the median closure's noise that
    :func:`common_closure_noise` gives every closure presumes the true closures are the majority (a
    drifting grid whose clique keeps 22 of 173; a city grid whose growth one false closure in the
    clique stopped at 46 %).  Such a set first asks its suspects (below: a false closure holding the
    true ones out goes, and a leave-one-out test costs less than an admission round), then admits by
    innovation regardless of ``admit``, against the chi-square bound rather than the relative rule
    (the residuals of a set missing true closures are no measure of the ones it misses); on the
    common noise a false closure is as tight as a true one, so its innovation still refutes it.

    Restart (with ``reinitialize``, the initialization over odometry and the closures it is
    given): the start was built through the seed, and the seed's false closures bent it; the set
    that first settles on a map grown from there can sit in a local minimum they made, so, once,
    LM also runs from ``reinitialize(kept)`` and the lower cost goes on.  (torus3D with 30 % false
    closures: that set's cost 11,435 from the start, 8,630 from its own initialization; the map
    bent by 4.7 % of the extent before, 1.4 % after.)

    Probe (with ``probe``, on graphs of more than
    :data:`~slam.backend.innovation.SPARSE_COVARIANCE_MAX` unknowns without ``admit``, for sets that
    are no minority): a closure outside the set does not pull the map, and the map relaxes away from
    where it would fit; a part of the map whose true closures are all outside misfits each of them,
    although they agree with one another.  So, when the prune ends, the :data:`PROBE_SCREEN`
    closures outside of smallest residual (not refuted; twice as many after a probe all of whose
    closures fit, as the prune asks twice as many suspects) are heard under a redescending kernel
    (:func:`_probe`) at the admission's bound (the relative rule's too, for a set the prune has
    cleared): those that fit the probe's map join, the growth, from there, judges them again on the
    Gaussian map, and the prune asks its suspects again; when it ends, the set is probed again,
    until a probe brings in none (a closure a probe brought in is not heard by a later one: the
    Gaussian map has judged it).  (torus3D with 10 % false closures: 602 true
    closures were outside at squared residuals 17-148, and the map bent by 1.05 % of the extent;
    after the probes 12 are, at 0.1 %.)  It stands in for the admission by innovation, which on such
    graphs costs a Bayes-tree query per 50 closures; where the map is loose, a false closure can fit
    the probe's map as it fits the Gaussian one once in (intel with 30 %, seed 0: one, innovation
    2.7, bending the map by 0.2 % of the extent), which no test here refutes.

    Prune: a false closure that joined bends the map until it fits.  Its *innovation* tells: the
    closure's squared Mahalanobis distance from the optimum without it, under the closure's
    covariance plus that of the prediction (the joint marginal of its two poses), as an EKF gates a
    measurement, against the chi-square bound on the largest of as many statistics as closures
    kept (:func:`~slam.backend.robust.family_bound`: the suspects are the largest of them all).  The
    ``suspects`` kept closures of largest linearized deleted residual (:func:`_suspects`) get this
    exact test together, one re-optimization without them all (:func:`_leave_out`); a failing one
    is dropped (for good, but for the hearing below) and the growth resumes; it stops when no
    suspect fails.  While every suspect of a round fails, the next round asks twice as many, and
    before any admission, since the false closures left bend the map toward what it would let in
    (an admission that let in many false closures, as a minority set's can, costs a few rounds, not
    one per closure); a wider round that refutes none is asked again at ``suspects`` on the same map,
    so the stopping rule is the same.
    When the prune ends, the closures a group refuted are heard once more on the final map, by the
    admission's innovation test: a group is judged on a map without all its suspects, where other
    false closures may still bend the map (a wide group reaches down the ranking: on smallGrid3D
    with 50 %, a true closure's innovation there was 43 against the bound 16.8).
    ``outlier_ratio`` also drops a suspect whose innovation exceeds that many times the largest
    residual of the closures left at the optimum without the suspects (``None``: off): for files
    whose covariances are far looser than their errors, where the chi-square bound cannot refute a
    false closure that bent the map (parking-garage with 30 % false closures, seed 2: innovation
    0.82 against the bound 16.8, the true closures' residuals at most 0.017).  What this rule alone
    refutes in a group is asked one at a time, since the true suspects left out make that largest
    residual smaller. Its default, 5, was chosen on that file: no value follows from the graph yet
    (issue 27).
    """
    odometry, loops = np.flatnonzero(pg.odometry), pg.loop_closures
    banned = np.zeros(len(pg.edges), bool)
    if excluded is not None:
        banned[excluded] = True
    admitted = np.zeros(len(pg.edges), bool)  # by innovation: only the prune drops them
    seed = np.asarray(seed)
    seed = seed[~banned[seed]]
    fitting = np.ones(len(seed), bool)
    if gate_start and len(seed):
        r2 = residual_chi2(pg, values)[seed]
        fitting = (r2 < bound) | _joins_chains(pg, seed)
        if np.median(r2) >= bound:
            fitting[:] = True  # a start most of the seed misfits is no judge of it
    kept, iterations = seed[fitting], 0
    growing = True  # the set changes (or has changed): its map need only be near the optimum
    asked = False  # this map's suspects were asked and none was refuted (reset when the set changes)
    pruning = False  # the last prune refuted every suspect it asked: more false closures are likely in
    ask = suspects  # how many suspects the next prune leaves out
    doubtful = np.zeros(len(pg.edges), bool)  # refuted by a group: heard again when the prune ends
    heard_once = np.zeros(len(pg.edges), bool)
    probed = False  # the closures outside were heard under a redescending kernel (_probe)
    screen = PROBE_SCREEN  # how many closures outside the next probe hears
    probe_joined = np.zeros(len(pg.edges), bool)  # brought in by a probe: judged by the Gaussian map
    memo: dict = {}  # the admission and the prune of one map share its factorization (linearized_sparse)
    # the probe stands in for the admission by innovation, on graphs too large for one factorization
    may_probe = probe and not admit and len(pg.keys) * pg.dim > SPARSE_COVARIANCE_MAX

    def prune(
        kept: np.ndarray, values: gtsam.Values, graph: gtsam.NonlinearFactorGraph, r2: np.ndarray, count: int
    ) -> tuple[np.ndarray, gtsam.Values, np.ndarray, int, int]:
        """``count`` suspects of ``kept`` left out together (:func:`_leave_out`), the refuted ones
        banned (and, refuted by a group, to be heard again); also returns how many were asked."""
        asking = _suspects(pg, graph, values, kept, r2, count, memo=memo)
        kept, values, refuted, n = _leave_out(
            pg,
            odometry,
            kept,
            values,
            asking,
            family_bound(bound, pg.dim, len(kept)),
            outlier_ratio,
            max_iterations,
        )
        banned[refuted] = True
        doubtful[refuted] = (len(asking) > 1) & ~heard_once[refuted]
        return kept, values, refuted, n, len(asking)

    def ask_suspects(
        kept: np.ndarray, values: gtsam.Values, graph: gtsam.NonlinearFactorGraph, r2: np.ndarray
    ) -> tuple[np.ndarray, gtsam.Values, np.ndarray, int]:
        """One round of the prune: ``ask`` suspects (again at ``suspects`` if a wider group refuted
        none); the next round's size and ``pruning`` follow from how many were refuted."""
        nonlocal ask, pruning
        kept, values, refuted, n, asked_count = prune(kept, values, graph, r2, ask)
        if not len(refuted) and ask > suspects:  # a wide group refuted none: ask the first size
            ask = suspects
            kept, values, refuted, m, asked_count = prune(kept, values, graph, r2, ask)
            n += m
        # every suspect refuted: more false closures are likely left, ask twice as many
        pruning = len(refuted) > 0 and len(refuted) == asked_count
        ask = 2 * ask if pruning else suspects
        return kept, values, refuted, n

    for _ in range(4 * len(loops) + 10):
        memo.clear()  # a new graph: the last one's inverse is of no use (up to 200 MB)
        graph = build_graph(pg, np.sort(np.concatenate([odometry, kept])))
        values, n = levenberg_marquardt(graph, values, growth_iterations if growing else max_iterations)
        iterations += n
        r2 = residual_chi2(pg, values)
        grown = loops[((r2[loops] < bound) | admitted[loops]) & ~banned[loops]]
        if not np.array_equal(grown, kept):
            kept, growing, asked = grown, True, False
            continue
        if growing:  # settled on a map not yet converged: converge, then look again
            growing = False
            continue
        if reinitialize is not None:  # once: the seed's false closures bent the start, try one they did not
            start, reinitialize = partial(reinitialize, kept), None
            values, n, restarted = restart(graph, values, start, max_iterations)
            iterations += n
            if restarted:
                continue
        # while the prune refutes every suspect it asks, it goes on before anything is admitted: the
        # false closures left in bend the map toward what the admission would then let in, and each
        # admission costs a converged optimization (smallGrid3D with 50 %: one between each two prunes)
        if pruning:
            kept, values, refuted, n = ask_suspects(kept, values, graph, r2)
            iterations += n
            if len(refuted):
                continue
            asked = True
        minority = 2 * len(kept) < len(loops)
        # with the relative rule, the admission's bound is relative too, but for a minority set:
        # the residuals of a set missing true closures are no measure of the ones it misses
        relative = outlier_ratio is not None and len(kept) >= 10 and not minority
        ceiling = min(bound, outlier_ratio * r2[kept].max()) if relative else bound
        # a set of fewer than half the closures misses true ones (common_closure_noise's premise:
        # true closures are the majority): look for them by innovation, as with ``admit``, once its
        # suspects have been asked (a false closure holding them out goes first, and costs less)
        if minority and not asked:
            kept, values, refuted, n, _ = prune(kept, values, graph, r2, suspects)
            iterations += n
            if len(refuted):
                continue
            asked = True
        outside = loops[~banned[loops] & ~np.isin(loops, kept)]
        # the seed's closures the start gate dropped answer to the innovation test, as any
        # closure outside does with ``admit``
        candidates = outside if admit or minority else np.intersect1d(outside, seed[~fitting])
        joining = _admissible(pg, graph, values, candidates, r2, ceiling, memo=memo)
        if len(joining):
            # the set changed: its next maps need only be near the optimum, as in the growth (LM
            # through the false closures a minority set's admission lets in took 60 iterations)
            admitted[joining], asked, growing = True, False, True
            kept = np.union1d(kept, joining)
            continue
        # a set whose suspects were asked on this map has nothing left to ask
        if not asked:
            kept, values, refuted, n = ask_suspects(kept, values, graph, r2)
            iterations += n
            if len(refuted):
                continue
        # the prune ends.  A group is judged on a map without all of its suspects, and false
        # closures may still bend it: a true closure can misfit it (a wide group reaches down the
        # ranking).  Those a group refuted are heard once more on this map, by the admission's rule.
        again = np.flatnonzero(doubtful)
        heard = _admissible(pg, graph, values, again, r2, ceiling, screen=len(again), memo=memo)
        heard_once |= doubtful  # refuted again, a closure stays out: the loop ends
        doubtful[:] = False
        if not len(heard):
            # the probe stands in for the admission by innovation where that is dear (a graph too
            # large for one factorization, a set that is no minority: a minority set admits by
            # innovation anyway), once the prune has ended: the relative rule's ceiling is then that
            # of a set the prune cleared (parking-garage with 50 %: probed before, at the bound the
            # seed's false closures set, a hundred false closures fit).  Where marginals are cheap the
            # admission is the better judge: it hears each closure on the map without it
            if not may_probe or probed or minority:
                break
            probed = True
            # a closure a probe brought in and the Gaussian map then turned out is not heard again:
            # each probe brings new closures or is the last (intel with 30 %, seed 1, on its own
            # covariances: the same 3 false closures fit every probe and left every growth, 3,000 rounds)
            outside = loops[~banned[loops] & ~probe_joined[loops] & ~np.isin(loops, kept)]
            heard = outside[np.argsort(r2[outside], kind="stable")[:screen]]
            probed_map, n = _probe(pg, odometry, kept, heard, values, ceiling, PROBE_ITERATIONS)
            iterations += n
            fits = heard[residual_chi2(pg, probed_map)[heard] < ceiling]
            # every one heard fit: more are likely outside, the next probe hears twice as many
            screen = 2 * screen if len(fits) == len(heard) else PROBE_SCREEN
            if not len(fits):
                break
            probe_joined[fits] = True
            # the set grows from the probe's map; once the prune ends again, probe again (its
            # suspects asked again: the set is a new one)
            kept, values, growing, probed, asked = np.union1d(kept, fits), probed_map, True, False, False
            continue
        banned[heard], admitted[heard], asked = False, True, False
        kept = np.union1d(kept, heard)
    return kept, values, iterations


def restart(
    graph: gtsam.NonlinearFactorGraph,
    values: gtsam.Values,
    start: Callable[[], gtsam.Values],
    max_iterations: int,
) -> tuple[gtsam.Values, int, bool]:
    """The lower-cost optimum of ``graph`` of ``values`` (converged) and LM from ``start()``; the
    LM iterations spent; whether the restart won.  ``start`` raising ``RuntimeError`` (gtsam: no
    initialization over these edges) keeps ``values``."""
    try:
        initial = start()
    except RuntimeError:
        return values, 0, False
    fresh, iterations = levenberg_marquardt(graph, initial, max_iterations)
    if graph.error(fresh) < graph.error(values):
        return fresh, iterations, True
    return values, iterations, False


def _leave_out(
    pg: PoseGraph,
    odometry: np.ndarray,
    kept: np.ndarray,
    values: gtsam.Values,
    suspects: np.ndarray,
    bound: float,
    outlier_ratio: float | None,
    max_iterations: int,
    one_at_a_time: bool = False,
) -> tuple[np.ndarray, gtsam.Values, np.ndarray, int]:
    """The prune of :func:`consensus`: ``suspects`` left out of ``kept`` together, each refuted by its
    innovation at the optimum without them; the kept closures and a start for their optimum, the
    refuted ones, the LM iterations spent.  ``one_at_a_time``: each suspect left out in turn, a
    refuted one gone before the next is asked.

    One re-optimization for the group rather than one per suspect: leaving the others out too only
    loosens the map around them, which lowers their innovations, and leaves out with them the false
    suspects that would bend the map a true one is judged on.  The relative rule's largest residual,
    though, is the smaller for the true suspects left out: the suspects only it refutes are asked
    one at a time, as are all of them where the group leaves poses free (no marginals).
    """
    if one_at_a_time:
        refuted, iterations = [], 0
        for c in suspects.tolist():
            kept, values, out, n = _leave_out(
                pg, odometry, kept, values, np.array([c]), bound, outlier_ratio, max_iterations
            )
            iterations += n
            refuted.extend(out.tolist())
        return kept, values, np.array(refuted, int), iterations
    if not len(suspects):  # none ranked (the map's marginals were indeterminate)
        return kept, values, suspects, 0
    without = np.setdiff1d(kept, suspects)
    rest = build_graph(pg, np.sort(np.concatenate([odometry, without])))
    alone, iterations = levenberg_marquardt(rest, values, max_iterations)
    innovation = innovations(pg, rest, alone, suspects, +1.0)
    if not len(innovation):
        if len(suspects) == 1:
            return kept, values, suspects[:0], iterations
        kept, values, refuted, n = _leave_out(
            pg, odometry, kept, values, suspects, bound, outlier_ratio, max_iterations, one_at_a_time=True
        )
        return kept, values, refuted, iterations + n
    out = innovation > bound
    relative = np.zeros_like(out)
    if outlier_ratio is not None and len(without) >= 10:
        relative = ~out & (innovation > outlier_ratio * residual_chi2(pg, alone)[without].max())
    if len(suspects) > 1 and relative.any():
        # the relative rule's largest residual is the smaller for the true suspects left out too
        # (CSAIL with 50 %: a true closure refuted so): what it alone refutes is asked one at a time,
        # each from the optimum without every suspect, the nearer start where it bent the map
        # (city10000 with 50 %, seed 1: 14 LM iterations from the map with it)
        refuted = suspects[out]
        rest, start, more, n = _leave_out(
            pg, odometry, np.setdiff1d(kept, refuted), alone, suspects[relative], bound, outlier_ratio,
            max_iterations, one_at_a_time=True,
        )  # fmt: skip
        refuted = np.concatenate([refuted, more])
        if not len(refuted):  # the map of the set as it was, the optimum its tests were made on
            return kept, values, refuted, iterations + n
        return rest, start, refuted, iterations + n
    refuted = suspects[out | relative]
    if not len(refuted):
        return kept, values, refuted, iterations
    # the optimum without every suspect is the nearer start for the set without the refuted ones
    return np.setdiff1d(kept, refuted), alone, refuted, iterations


def _probe(
    pg: PoseGraph,
    odometry: np.ndarray,
    kept: np.ndarray,
    outside: np.ndarray,
    values: gtsam.Values,
    bound: float,
    iterations: int,
) -> tuple[gtsam.Values, int]:
    """The map of odometry, ``kept`` and the closures ``outside`` under Cauchy's kernel at the
    chi-square ``bound`` (on the whitened residual norm, ``sqrt(bound)``), at most ``iterations`` LM
    iterations from ``values``; and the iterations spent.

    A closure outside the set does not pull the map, so the map relaxes away from where it would
    fit: a part of the map whose true closures are all outside misfits each of them although they
    agree with one another (torus3D with 10 % false closures: 602 true closures outside at squared
    residuals 17-148, and the optimum with all of them in is the clean one, three LM iterations
    away).  Under a redescending kernel the closures that agree pull together, while a random
    false closure's pull fades as ``bound / r`` with its residual ``r``; those that fit the probe's
    map go on to the growth, where the Gaussian optimum judges them again.  The consensus gives it
    :data:`PROBE_ITERATIONS`: LM under the kernel with many random closures converges slowly, and
    each iteration costs the fill of their random pairs (intel with 30 % false closures: 30
    iterations, 0.8 s a probe converged, 5x the rest of the consensus).
    """
    if not len(outside):
        return values, 0
    graph = build_graph(pg, np.sort(np.concatenate([odometry, kept])))
    heard = build_graph(pg, outside, kernel="cauchy", kernel_parameter=float(np.sqrt(bound)))
    for i in range(1, heard.size()):  # factor 0 is the gauge prior, already in ``graph``
        graph.add(heard.at(i))
    return levenberg_marquardt(graph, values, iterations)


def _joins_chains(pg: PoseGraph, closures: np.ndarray) -> np.ndarray:
    """Which ``closures`` join two odometry chains (a file of sessions with no odometry between)."""
    chain = pg.odometry_chain[np.searchsorted(pg.keys, pg.edges[closures])]
    return chain[:, 0] != chain[:, 1]


def _admissible(
    pg: PoseGraph,
    graph: gtsam.NonlinearFactorGraph,
    values: gtsam.Values,
    outside: np.ndarray,
    r2: np.ndarray,
    bound: float,
    screen: int = 200,
    memo: dict | None = None,
) -> np.ndarray:
    """Of the ``screen`` closures of ``outside`` with the smallest residual, those whose innovation
    at ``values`` (the optimum of ``graph``) is within ``bound``.

    Where the kept closures leave part of the map loose, a true closure's residual there is large
    but so is the uncertainty of its prediction: its residual can be far above the bound, even
    above those of random false closures, while its innovation is within the bound.
    """
    if not len(outside):
        return outside
    candidates = outside[np.argsort(r2[outside], kind="stable")[:screen]]
    innovation = innovations(pg, graph, values, candidates, +1.0, memo)
    return np.sort(candidates[innovation < bound]) if len(innovation) else outside[:0]


def _suspects(
    pg: PoseGraph,
    graph: gtsam.NonlinearFactorGraph,
    values: gtsam.Values,
    kept: np.ndarray,
    r2: np.ndarray,
    count: int,
    screen: int = 100,
    memo: dict | None = None,
) -> np.ndarray:
    """Of the ``screen`` closures of ``kept`` with the largest residual (``r2``: every edge's
    squared residual at ``values``), the ``count`` with the largest linearized deleted residual.

    For a closure with whitened residual ``e`` and whitened Jacobian ``A`` on its two poses, whose
    joint marginal covariance is ``S``, the residual it would have at the optimum without it is, to
    first order, ``e^T (I - A S A^T)^-1 e``: a closure that alone holds two parts of the map
    together (leverage ``A S A^T`` near 1) absorbs its own error.  A false closure the clique kept
    can therefore rank low by residual and first by deleted residual: hence a wide screen by
    residual, then the ranking by deleted residual.
    """
    if count <= 0 or not len(kept):
        return kept[:0]
    kept = kept[np.argsort(-r2[kept], kind="stable")[:screen]]
    deleted = innovations(pg, graph, values, kept, -1.0, memo)
    return kept[np.argsort(-deleted, kind="stable")[:count]] if len(deleted) else kept[:0]
