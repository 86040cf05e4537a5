"""The furcation correction ladder on failure classes with a known answer."""

from __future__ import annotations

import numpy as np
import pytest

import vascmesh.io as vio
from vascmesh import geometry
from conftest import data_file
from vascmesh.errors import EditError
from vascmesh.mesh.correct import LAST_RESORT, correct
from vascmesh.mesh.parts import MeshOptions, build_furcation
from vascmesh.model import fit
from vascmesh.model.adjust import regularize_furcation, turn_daughters
from vascmesh.model.geometry import t_at_arc
from vascmesh.network import Network

# ideal-network file: id length radius n_points angle_deg parent_id; a trifurcation whose two
# side daughters leave backwards (110 and -105 degrees from the trunk), the middle one forwards
BACKWARD = """\
0 20 1.2 41 0 -1
1 15 0.8 31 110 0
2 15 0.9 31 15 0
3 15 0.7 31 -105 0
"""


@pytest.fixture(scope="module")
def backward_model(tmp_path_factory):
    path = tmp_path_factory.mktemp("backward") / "backward.txt"
    path.write_text(BACKWARD)
    return fit(vio.read(path))


def _angle_from_parent(model, daughter, arc_mm):
    """Angle (deg) between the parent's end tangent and the chord from the furcation point to
    the daughter's centerline ``arc_mm`` on."""
    parent = model.vessels[model.furcations[0].parent]
    origin = parent.evaluate(1.0)[0, :3]
    axis = parent.evaluate(1.0, 1)[0, :3]
    dv = model.vessels[daughter]
    chord = dv.evaluate(float(t_at_arc(dv, arc_mm)))[0, :3] - origin
    return float(np.degrees(np.arccos(chord @ axis / np.linalg.norm(chord) / np.linalg.norm(axis))))


def test_turn_daughters_turns_only_the_backward_ones(backward_model):
    model = backward_model
    f = model.furcations[0]
    assert f.degree == 3
    before = {d: _angle_from_parent(model, d, 2.0) for d in f.daughters}
    backward = sorted(d for d, a in before.items() if a > 90)
    assert len(backward) == 2
    edit, dev_mm, dev_r = turn_daughters(model, 0, max_angle_deg=60.0, reach_radii=3.0)
    assert set(backward) <= set(edit.vessels) and edit.furcations == (0,)
    for d in f.daughters:
        if d in backward:
            # straight at 60 deg over its first 3 radii, then back to its data
            assert _angle_from_parent(edit.model, d, 2.0) == pytest.approx(60.0, abs=8.0)
            far = float(model.vessels[d].length_mm) - 1.0
            assert _angle_from_parent(edit.model, d, far) == pytest.approx(_angle_from_parent(model, d, far), abs=5.0)
        else:  # the forward daughter keeps its spline (its cut moves with the new block)
            np.testing.assert_array_equal(edit.model.vessels[d].control_points, model.vessels[d].control_points)
    # a chord turned by ~50 deg over ~2.4 mm moves by ~2 mm: the reported departure says so
    assert 1.0 < dev_mm < 5.0 and dev_r > 1.0
    assert model.vessels[backward[0]] is not edit.model.vessels[backward[0]]  # the input is untouched
    with pytest.raises(EditError, match="no daughter"):
        turn_daughters(model, 0, max_angle_deg=150.0)


def test_a_merged_trifurcation_left_inverted_by_the_ladder_is_untangled_by_turning_its_daughters(
        shared_data, monkeypatch):
    """BraVa BG08records furcation 48 (daughters: branches 216, 213 and 99 once conditioned): a merged
    trifurcation whose two side daughters leave at 101-106 degrees.  Cropped to those
    branches it is one 3-furcation; no rung of the ladder untangles it (36 inverted cells
    at 16 nodes), longer cuts make it valid far under the target (0.05), turning its
    backward daughters takes it to the target (0, min 0.37)."""
    from vascmesh import edit, pipeline
    from vascmesh.mesh import correct as correct_module

    net = pipeline.load(data_file(shared_data, "centerlines/brava/BG08records.swc"))
    model = pipeline.fit(edit.crop(net, [216, 213, 99]).network)
    assert [(f.degree, len(f.internal)) for f in model.furcations] == [(3, 1)]
    options = MeshOptions(nodes=16, density=0.5)
    result = correct(model, options)
    block = result.furcation_parts[0]
    assert block.n_bad == 0 and block.min_quality > 0.3
    turned = [c for c in result.corrections if c.kind == "daughters_turned"]
    assert len(turned) == 1 and turned[0].furcation == 0 and 1.0 < turned[0].deviation_radii < 4.0
    assert "turned to" in turned[0].message and turned[0].point_ids  # the file's ids of the furcation point
    monkeypatch.setattr(correct_module, "LAST_RESORT", ())
    twice = correct(model, options).furcation_parts[0]
    assert twice.n_bad == 0 and twice.min_quality > 0.3  # the ladder twice, the second from the first's block
    monkeypatch.setattr(correct_module, "LADDER_PASSES", 1)  # the stages of one pass
    longer_cuts = correct(model, options).furcation_parts[0]
    assert longer_cuts.n_bad == 0 and longer_cuts.min_quality < 0.1  # valid, far under the target
    monkeypatch.setattr(correct_module, "LONGER_CUTS", ())
    ladder = correct(model, options).furcation_parts[0]
    assert ladder.n_bad > 10  # one pass of the ladder alone leaves it inverted
    # a ladder that leaves it valid far under the target (thinned to 0.6: 0.05) gets the
    # last resort too (under FAR_UNDER x the target), its turned daughters sweeping no worse
    monkeypatch.setattr(correct_module, "LAST_RESORT", LAST_RESORT)
    monkeypatch.setattr(correct_module, "FURCATION_LADDER", (("radius_scaled", {"factor": 0.6}),))
    far = correct(model, options)
    assert far.furcation_parts[0].min_quality > 0.3 and [c.kind for c in far.corrections] == ["daughters_turned"]
    monkeypatch.setattr(correct_module, "FAR_UNDER", 0.0)
    kept = correct(model, options)
    assert kept.furcation_parts[0].n_bad == 0 and kept.furcation_parts[0].min_quality < 0.1
    assert [c.kind for c in kept.corrections] == ["radius_scaled"]


def test_a_valid_block_under_the_target_is_not_traded_for_turned_daughters(backward_model):
    """The last resort is for inverted blocks only: the backward trifurcation's block is
    valid (min 0.11 unoptimised, no inverted cell), so its daughters stay where the data put them."""
    options = MeshOptions(nodes=16, density=0.5)
    plain = build_furcation(0, backward_model.furcations[0], options.template, options.density)
    assert plain.n_bad == 0
    result = correct(backward_model, options)
    assert "daughters_turned" not in [c.kind for c in result.corrections]
    assert {kind for kind, _ in LAST_RESORT} == {"daughters_turned"}


class _Block:
    """A furcation block as the correction ladder sees it: whether it passes, its rank."""

    def __init__(self, furcation: int, passes: bool, rank: int, n_bad: int = 0):
        self.furcation, self._passes, self._rank, self.n_bad = furcation, passes, rank, n_bad

    def passes(self, target):
        return self._passes

    def rank(self):
        return (self._rank,)


@pytest.mark.parametrize("before, after, harm", [
    ((True, 0), (False, 5), 1),  # a neighbour that passed would not: harm
    ((False, 3), (False, 5), 0),  # one already under the target is corrected in its turn
    ((True, 0), (True, 1), 0),  # one that still passes may change
    ((False, 3), (False, 9, 16868), 1),  # valid under the target -> inverted: harm (BG0002records 98)
    ((False, 3, 20), (False, 9, 40), 0),  # already inverted: corrected in its turn
])
def test_a_trial_that_breaks_a_furcation_later_in_the_loop_is_harm(before, after, harm):
    """On BraVa BG0019 at the defaults furcation 50's regularisation took furcation 53
    (not corrected yet) from 0.305 to 0.086, and 53's own ladder then stopped at 0.136;
    counted as harm, the ladder goes on, 50 is corrected otherwise and 53 keeps 0.324.
    A block without inverted cells that a trial would invert is harmed too, under the
    target or not (BG0002records: furcation 94's recut inverted 98)."""
    from vascmesh.mesh.correct import _harm

    trial = {5: _Block(5, False, 9), 7: _Block(7, *after), 3: _Block(3, False, 9)}
    current = {7: _Block(7, *before), 3: _Block(3, True, 0)}
    assert _harm(trial, 5, 0.3, current.__getitem__).count == harm  # 3 < 5: not counted here


def test_of_trials_that_pass_but_harm_a_neighbour_the_least_harmful_is_kept():
    """Of passing trials that all harm a neighbour not corrected yet, the one whose worst
    harmed block ranks best is kept (it was the first: on BraVa BG06records at the
    defaults the least harmful one raised the lowest block from 0.055 to 0.152); a trial
    harming none is kept before any of them, one that passes before one that does not."""
    from vascmesh.mesh.correct import _choose, _harm, _Trial

    current = {76: _Block(76, True, 0)}
    inverting = {74: _Block(74, True, 1), 76: _Block(76, False, 9, n_bad=4174)}
    lowering = {74: _Block(74, True, 2), 76: _Block(76, False, 3)}
    sparing = {74: _Block(74, True, 3), 76: _Block(76, True, 1)}
    failing = {74: _Block(74, False, 0), 76: _Block(76, True, 0)}

    def trial(parts):
        return _Trial(parts[74].rank(), "outlets_recut", {}, None, parts, None, _harm(parts, 74, 0.3, current.__getitem__))

    first, second, third, fourth = map(trial, (inverting, lowering, sparing, failing))
    assert first.harm.count == second.harm.count == 1 and first.harm > second.harm
    assert _choose([first, second], 74, 0.3) is second
    assert _choose([first, second, third], 74, 0.3) is third
    assert _choose([fourth, first], 74, 0.3) is first  # one that passes before one that does not
    assert _choose([fourth], 74, 0.3) is fourth
    assert _choose([], 74, 0.3) is None


@pytest.mark.slow
def test_a_regular_y_rejoining_its_data_over_5_radii_passes_where_3_radii_inverts(shared_data):
    """BraVa BG18records furcation 33 (branches 64-66): a plain bifurcation left at -0.02
    (31 inverted cells) by the data.  Made a regular Y (40 deg either side) that rejoins
    its data over 3 radii it folds (thousands of inverted cells); over 5 radii it passes
    (~0.42), and the ladder keeps that rung."""
    from vascmesh import edit, pipeline
    from vascmesh.mesh import correct as correct_module

    net = pipeline.load(data_file(shared_data, "centerlines/brava/BG18records.swc"))
    model = pipeline.fit(edit.crop(net, [64, 65, 66]).network)
    assert [f.degree for f in model.furcations] == [2]
    options = MeshOptions()
    plain = build_furcation(0, model.furcations[0], options.template, options.density)
    assert plain.n_bad > 0
    result = correct(model, options)
    block = result.furcation_parts[0]
    assert block.n_bad == 0 and block.min_quality >= 0.3
    kept = [c for c in result.corrections if c.furcation == 0 and c.stage == "mesh"]
    assert [c.kind for c in kept] == ["junction_regularized"]
    assert "rejoining their data 5 radii on" in kept[0].message and 1.0 < kept[0].deviation_radii < 5.0
    assert ("junction_regularized", {"spread_deg": 40.0, "max_turn_deg": 40.0, "reach_radii": 5.0}) \
        in correct_module.FURCATION_LADDER
    over_3, _, _ = regularize_furcation(model, 0, spread_deg=40.0, max_turn_deg=40.0, reach_radii=3.0)
    assert build_furcation(0, over_3.model.furcations[0], options.template, options.density).n_bad > 100


@pytest.mark.slow
def test_a_block_the_wall_holds_inverted_is_untangled_by_freeing_its_wall(shared_data, monkeypatch):
    """BraVa BG0002.CNG furcation 0 at the defaults: a merged 4-furcation whose daughters
    leave at 93-129 degrees.  The ladder's best rung (lumen thinned to 0.7, cuts at 4 radii)
    left 8 cells at -0.014 when the wall could move 0.05 radii; freed within 0.15 radii
    for up to three passes the wall moves ~0.1 radii and the block passes (min ~0.30)."""
    from vascmesh import pipeline
    from vascmesh.mesh import parts as parts_module
    from vascmesh.model.adjust import scale_furcation_radius
    from vascmesh.model.fit import adjust_cuts

    model = pipeline.fit(pipeline.load(data_file(shared_data, "centerlines/brava/BG0002.CNG.swc")))
    assert (model.furcations[0].degree, len(model.furcations[0].internal)) == (4, 2)
    thinned, _ = scale_furcation_radius(model, 0, 0.7)
    furcation = adjust_cuts(thinned.model, 0, outlet_cut_radii=4.0).model.furcations[0]
    options = MeshOptions()
    part = build_furcation(0, furcation, options.template, options.density)
    radius = float(furcation.inlet.radius)
    assert part.n_bad == 0 and part.min_quality > 0.25
    moved = float(part.repair.split("wall nodes freed to untangle ")[1].split("(moved ")[1].split(" mm")[0])
    assert 0.05 * radius < moved <= parts_module.UNTANGLE_MAX_MOVE * radius
    assert "radii, at most" in part.repair
    monkeypatch.setattr(parts_module, "UNTANGLE_MAX_MOVE", 0.05)
    held = build_furcation(0, furcation, options.template, options.density)
    assert held.n_bad > 0 and "wall nodes freed" not in (held.repair or "")


@pytest.mark.parametrize("angle, cut", [(150, True), (120, False)])
def test_a_block_cutting_across_a_u_turn_is_listed_as_a_correction(tmp_path, angle, cut):
    """A daughter leaving at 150 degrees (a U-turn at the junction, as CEREBRAL furcation 0)
    cannot be followed by a tube bending no tighter than the lumen allows: the cuts move
    out and the block's tubes pass ~3 mm (2.9 radii) from the data points of the bend.
    That departure is listed (``bend_cut``, with the file's point ids) instead of staying
    silent; a daughter at 120 degrees is rounded within the limit (1.4 radii)."""
    path = tmp_path / "u.txt"
    path.write_text(f"0 20 1.2 41 0 -1\n1 15 1.0 31 {angle} 0\n2 10 0.4 21 10 0\n")
    network = vio.read(path)
    result = correct(fit(network), MeshOptions(nodes=16, density=0.5))
    cuts = [c for c in result.corrections if c.kind == "bend_cut"]
    assert len(cuts) == int(cut)
    if cut:
        (c,) = cuts
        assert c.furcation == 0 and c.stage == "model" and 2.0 < c.deviation_radii < 4.0
        assert 2.0 < c.deviation_mm < 4.5 and c.length_mm > 10.0
        # the points cut across are the daughter's first ones (ids 41.. in the file)
        assert c.point_ids and all(40 <= i <= 71 for i in c.point_ids)
        assert "--max-correction" in c.message and "vessel(s) 1" in c.message
    assert result.furcation_parts[0].n_bad == 0


def _rolled_pair(gap_mm: float, roll_deg: float, step: float = 0.5) -> Network:
    """A bifurcation (trunk r 1 along z, daughters 30 deg either side in the xz plane) whose
    first daughter bifurcates again ``gap_mm`` on, its daughters in that plane rolled by
    ``roll_deg`` about the daughter: the two blocks' frames differ by the roll."""
    positions, radii, edges = [np.zeros(3)], [1.0], []

    def line(start, direction, length, radius):
        prev, origin = start, positions[start]
        for k in range(1, int(round(length / step)) + 1):
            positions.append(origin + direction * step * k)
            radii.append(radius)
            edges.append((prev, len(positions) - 1))
            prev = len(positions) - 1
        return prev

    trunk = line(0, np.array([0.0, 0.0, 1.0]), 20.0, 1.0)
    half = np.radians(30.0)
    first = np.array([np.sin(half), 0.0, np.cos(half)])
    split = line(trunk, first, gap_mm, 0.8)
    line(trunk, np.array([-np.sin(half), 0.0, np.cos(half)]), 20.0, 0.8)
    side = geometry.rotation_matrix(first, roll_deg) @ geometry.unit(np.cross(first, [0.0, 1.0, 0.0]))
    for sign in (1.0, -1.0):
        line(split, geometry.unit(np.cos(half) * first + sign * np.sin(half) * side), 15.0, 0.65)
    return Network(np.array(positions), np.array(radii), np.array(edges))


def test_the_twist_of_a_short_vessel_between_two_blocks_is_taken_by_the_upstream_block():
    """Two bifurcations 3.7 mm apart whose planes differ by 44 degrees: the vessel between
    their blocks is swept over 0.25 radii and takes the whole 44-degree twist (min ~0.31).
    Under a target of 0.35 the upstream block's outlet is turned: all of the twist leaves
    the block at ~0.26, so half of it is taken (the block ~0.36, the vessel's sweep twisted
    22 degrees, ~0.54); the model is unchanged."""
    from vascmesh import pipeline
    from vascmesh.mesh.parts import sweep_vessel
    from vascmesh.model.geometry import arc_at_t

    model = pipeline.fit(_rolled_pair(3.7, 44.0))
    assert [(f.degree, f.parent) for f in model.furcations] == [(2, 0), (2, 1)]
    vessel = model.vessels[1]
    assert arc_at_t(vessel, vessel.t_end) - arc_at_t(vessel, vessel.t_start) < 0.3 * 0.8
    options = MeshOptions()

    def sweep(result):
        parts = result.furcation_parts
        return sweep_vessel(result.model.vessels[1], options.template, options.density,
                            upstream=(parts[0], 0), downstream=parts[1])

    plain = correct(model, options)
    assert abs(sweep(plain).twist_deg - 44.0) < 1.0 and 0.3 <= np.min(sweep(plain).quality) < 0.35
    assert "turned" not in (plain.furcation_parts[0].repair or "")
    strict = correct(model, options, target=0.35)
    untwisted = sweep(strict)
    assert abs(untwisted.twist_deg - 22.0) < 1.0 and np.min(untwisted.quality) > 0.5
    assert "outlet 0 turned 22.0 deg to take the twist of vessel 1" in strict.furcation_parts[0].repair
    assert strict.furcation_parts[0].passes(0.35) and not strict.corrections
    assert strict.model.vessels[1] is model.vessels[1]


@pytest.mark.slow
def test_a_block_one_pass_leaves_inverted_goes_through_the_ladder_again(shared_data):
    """vascpy's one_loop, thinned apart (16 nodes, density 0.5): its merged trifurcation 4
    (an internal vessel of 1.2 mm, a daughter leaving at 103 deg) keeps inverted cells after
    the whole ladder (thinned to 0.6 x: 168 inverted cells, min -0.97).  The ladder runs
    again from that block and thins it once more: every block is then valid, and the
    second correction reports the lumen thinned 0.36 x in all."""
    import re

    from vascmesh import pipeline

    model = pipeline.fit(pipeline.load(data_file(shared_data, "centerlines/graphs/one_loop.vtk")))
    done = correct(model, MeshOptions(16, 0.5))
    assert all(part.n_bad == 0 and part.solver.pyramid_errors == 0 for part in done.furcation_parts.values())
    at4 = [c for c in done.corrections if c.furcation == 4]
    assert [c.kind for c in at4] == ["radius_scaled", "radius_scaled"]
    first, second = at4
    # the first pass kept its best trial, still inverted; the second starts from it
    kept_first = float(re.search(r"-> min scaled Jacobian (-?[0-9.]+)", first.message).group(1))
    assert kept_first < 0
    assert " again: " in second.message and "0.36 x in all" in second.message
    assert float(re.search(r"\(block min scaled Jacobian (-?[0-9.]+)", second.message).group(1)) == kept_first
    assert second.deviation_radii >= 1 - 0.6 * 0.6 - 1e-9  # thinned 0.36 x in all
    assert 1 - 0.6 - 1e-9 <= first.deviation_radii < 1 - 0.6 * 0.6 + 0.4  # the first pass's own 0.6 x
    assert done.furcation_parts[4].min_quality > 0.1


def test_a_trial_leaving_a_furcation_off_its_reshaped_vessel_is_refused():
    """A furcation kept as it was beside a vessel that was reshaped (a rebuild that found
    the vessel too short for its cuts keeps the furcation): its inlet is off the vessel's
    centerline, so the vessel's sweep ends behind the block and a whole layer inverts
    (VesselGraph vertices.csv, vessels 1571 and 2318: 528 cells each).  The furcation is
    named stale, and a ladder trial making it so is refused; rebuilt, it is neither."""
    from pathlib import Path

    from vascmesh.mesh.correct import _full_trial
    from vascmesh.model.fit import edit_record, own_vessels, rebuild_furcations, stale_furcations

    model = fit(vio.read(Path(__file__).resolve().parents[1] / "examples" / "ideal_bifurcation.txt"))
    f = model.furcations[0]
    assert stale_furcations(model, range(len(model.vessels))) == []
    shifted = model.copy()
    own_vessels(shifted, [f.parent])
    pv = shifted.vessels[f.parent]
    r = float(f.inlet.radius)
    offset = np.linspace(0.0, 1.0, pv.control_points.shape[0])[:, None] * np.array([0.0, 1.5 * r, 0.0, 0.0])
    pv.control_points = pv.control_points + offset  # its end moved 1.5 radii sideways
    assert stale_furcations(shifted, [f.parent]) == [0]
    options = MeshOptions(16, 0.5)
    edit = edit_record(model, shifted, "parent moved, furcation kept")
    assert _full_trial(edit, 0, options.template, options.density, {}, 0.3, model) is None
    rebuilt = shifted.copy()
    rebuild_furcations(rebuilt, [f.parent])
    assert stale_furcations(rebuilt, [f.parent]) == []
    moved = rebuilt.vessels[f.parent]
    np.testing.assert_allclose(rebuilt.furcations[0].inlet.center, moved.evaluate(moved.t_end)[0, :3], atol=1e-9)
    trial = _full_trial(edit_record(model, rebuilt, "parent moved, furcation rebuilt"), 0, options.template,
                        options.density, {}, 0.3, model)
    assert trial is not None and trial[0].n_bad == 0
