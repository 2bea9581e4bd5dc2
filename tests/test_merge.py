"""Mesh merging (issue 5): correspondence, correction, stitching, CLI, against independent references."""
import json
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial import cKDTree

import lqh
from lqh.cli.main import main
from lqh.errors import InputError
from lqh.merge.merging import boundary_loops, loop_lam_for_radius, match_loops, triangle_quality
from lqh.core.shapes import merge_demo_pair, revolution_surface
from lqh.merge.merging import loop_partner
from conftest import shared_mesh
from merge_protocol import CUTS, Case, rotation

ASSETS = Path(__file__).resolve().parents[1] / "assets"


# ---------------------------------------------------------------- independent checks of an output mesh


def undirected_edge_counts(F):
    e = np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1)
    _, counts = np.unique(e, axis=0, return_counts=True)
    return counts


def check_stitched(out, rep, target, closed):
    """The stitching contract, checked from the output arrays alone."""
    Vt, Ft = target
    counts = undirected_edge_counts(out.F)
    assert counts.max() <= 2                                   # edge-manifold
    directed = np.concatenate([out.F[:, [0, 1]], out.F[:, [1, 2]], out.F[:, [2, 0]]])
    assert len(np.unique(directed, axis=0)) == len(directed)   # consistently oriented
    if closed:
        assert np.all(counts == 2)                             # watertight
    assert np.array_equal(out.V[:len(Vt)], Vt)                 # target vertices never move
    assert np.array_equal(out.F[:len(Ft)], Ft)
    d, _ = cKDTree(out.V).query(out.V, k=2)
    assert d[:, 1].min() > 0                                   # no duplicate vertices on the seam
    assert rep.seam_max_gap == 0 and rep.seam_open_edges == 0
    assert rep.edge_manifold and rep.oriented
    lqh.validate_mesh(out.V, out.F)                            # no zero-area or repeated faces


def source_flips(before_V, after_V, F):
    n0 = np.cross(before_V[F[:, 1]] - before_V[F[:, 0]], before_V[F[:, 2]] - before_V[F[:, 0]])
    n1 = np.cross(after_V[F[:, 1]] - after_V[F[:, 0]], after_V[F[:, 2]] - after_V[F[:, 0]])
    return int(np.sum(np.sum(n0 * n1, axis=1) <= 0))


# ---------------------------------------------------------------- boundary loops and correspondence


def test_boundary_loops_follow_the_faces():
    V, F = lqh.grid(3, 3)
    loops = boundary_loops(F, V)
    assert [lp.tolist() for lp in loops] == [[0, 1, 2, 5, 8, 7, 6, 3]]
    assert [lp.tolist() for lp in boundary_loops(F[:, ::-1])] == [[0, 3, 6, 7, 8, 5, 2, 1]]
    V, F = lqh.icosphere(1)
    assert boundary_loops(F) == []
    bow = np.array([[0, 1, 2], [0, 3, 4]])                     # two triangles touching at vertex 0
    with pytest.raises(lqh.MeshError, match="vertex 0 is shared by two boundary loops"):
        boundary_loops(bow)


def wobbly_loop(n, start=0.0):
    t = start + 2 * np.pi * np.arange(n) / n
    return np.stack([np.cos(t) * (1 + 0.2 * np.cos(3 * t)), np.sin(t) * (1 + 0.1 * np.sin(2 * t)),
                     0.15 * np.sin(2 * t)], axis=1)


@pytest.mark.parametrize("n_target", [60, 43])
def test_match_is_invariant_to_start_and_direction_of_the_target_loop(n_target):
    P = wobbly_loop(60) @ rotation([1, 2, 0], 7).T + [0.05, 0.0, 0.02]
    Q = wobbly_loop(n_target, start=0.01)
    ref = match_loops(P, Q)
    for k in (1, 17, n_target - 1):
        for reverse in (False, True):
            Qk = np.roll(Q[::-1] if reverse else Q, k, axis=0)
            m = match_loops(P, Qk)
            np.testing.assert_allclose(m.points, ref.points, atol=1e-12, rtol=0)
            np.testing.assert_allclose(m.R, ref.R, atol=1e-12)
            assert m.same_direction == (ref.same_direction != reverse)
            if n_target == 60:                                  # one to one: the same target vertices
                np.testing.assert_array_equal(Qk[m.vertex_map], Q[ref.vertex_map])


def test_match_recovers_a_rigid_motion_a_shift_and_a_reversal():
    P = wobbly_loop(50)
    R = rotation([0.2, 0.5, 1.0], 12.0)
    t = np.array([0.1, -0.05, 0.08])
    Q = np.roll((P @ R.T + t)[::-1], 13, axis=0)               # moved, reversed, starting elsewhere
    m = match_loops(P, Q)
    np.testing.assert_allclose(m.points, P @ R.T + t, atol=1e-12)
    np.testing.assert_allclose(m.R, R, atol=1e-9)
    np.testing.assert_allclose(m.t, t, atol=1e-9)
    assert not m.same_direction and m.residual < 1e-9


def test_loop_lam_matches_the_exact_band_of_a_straight_seam():
    # A long strip, the left edge held at p: the 1-D solution u = lam/4 (r - x)^2 (unit-area units)
    W, H, nx = 4.0, 1.0, 161
    V, F = lqh.grid(nx, 41, W, H)
    C = np.flatnonzero(V[:, 0] == 0)
    p, r = 0.05, 1.2
    A = W * H
    lam = loop_lam_for_radius(p, r, A)
    res = lqh.LocalizedField(V, F, "harmonic").solve(C, p / np.sqrt(A), lam)
    assert res.status == "solved"
    u = res.u * np.sqrt(A)
    h = W / (nx - 1)
    assert abs(V[res.support, 0].max() - r) <= 2 * h
    x = V[:, 0]
    exact = np.where(x < r, lam * (r - x) ** 2 / (4 * np.sqrt(A)), 0.0)
    np.testing.assert_allclose(u, exact, atol=0.02 * p)


# ---------------------------------------------------------------- the ground-truth protocol


@pytest.fixture(scope="module", params=list(CUTS))
def case(request):
    axis, q = CUTS[request.param]
    return Case(shared_mesh(request.param), axis, q)


def test_ground_truth_smooth_perturbation(case):
    VBp = case.smooth()
    got = {}
    for field in ("localized", "harmonic"):
        out, rep, r = case.run(VBp, field)
        check_stitched(out, rep, (case.VA, case.FA), closed=True)
        assert rep.seam_mode == "weld" and rep.boundary_loops == 0
        assert rep.output_vertices == len(case.VA) + len(case.VB) - len(case.loop)
        # the seam is back where it was cut: the source loop welded onto the same vertices
        np.testing.assert_array_equal(out.V[rep.source_to_output[case.loop]], case.VB[case.loop])
        assert source_flips(VBp, out.V[rep.source_to_output], case.FB) == rep.flipped_faces == 0
        got[field] = r
        print(case.length, field, r)
    assert got["localized"]["moved"] < got["harmonic"]["moved"] == len(case.VB)
    assert got["localized"]["far_error"] < got["harmonic"]["far_error"]
    assert got["localized"]["far_vertices"] > 0


def test_ground_truth_rigid_motion(case):
    VBp = case.rigid()
    for field in ("localized", "harmonic"):
        out, rep, r = case.run(VBp, field, align="none")
        check_stitched(out, rep, (case.VA, case.FA), closed=True)
        print("rigid motion, align none:", field, r)          # reported; no direction asserted
        # aligning the loops first undoes the motion exactly: the original comes back
        out, rep, r = case.run(VBp, field, align="rigid")
        check_stitched(out, rep, (case.VA, case.FA), closed=True)
        assert r["max_error"] < 1e-9
        assert rep.rigid_angle_deg == pytest.approx(3.0, abs=1e-6)


# ---------------------------------------------------------------- open meshes onto a generated partner


@pytest.mark.parametrize("name", ["hemisphere.obj", "camelhead.off",
                                  pytest.param("face.obj", marks=pytest.mark.slow)])
def test_open_mesh_onto_generated_partner(name):
    src = lqh.read_mesh(shared_mesh(name))
    target = loop_partner(src.V, src.F)
    moved = {}
    for field in ("localized", "harmonic"):
        out, rep = lqh.merge(src, target, field=field)
        check_stitched(out, rep, target, closed=True)
        assert rep.seam_mode == "strip" and rep.strip_faces == rep.source_loop_vertices + rep.target_loop_vertices
        assert source_flips(src.V, out.V[rep.source_to_output], src.F) == 0 and rep.flipped_faces == 0
        strip = out.F[-rep.strip_faces:]
        assert rep.min_quality_strip >= rep.min_quality_input
        assert triangle_quality(out.V, strip).min() >= min(triangle_quality(src.V, src.F).min(),
                                                           triangle_quality(*target).min())
        moved[field] = rep.moved_source_vertices
        print(name, field, rep.to_dict())
    assert moved["localized"] < moved["harmonic"] == len(src.V)


# ---------------------------------------------------------------- invariances


def permuted_target(target, shift):
    """The same target with relabelled vertices (its loop starts elsewhere) and reversed faces."""
    V, F = target
    loop = boundary_loops(F, V)[0]
    perm = np.arange(len(V))
    perm[loop] = np.roll(loop, shift)           # old vertex loop[i] becomes new vertex loop[i+shift]
    newV = np.empty_like(V)
    newV[perm] = V
    return newV, perm[F][:, ::-1].copy(), perm


@pytest.mark.parametrize("equal_counts", [True, False])
def test_reversed_and_shifted_target_loop_give_the_identical_merge(equal_counts):
    body, head = merge_demo_pair(n_theta_body=40, n_theta_head=40 if equal_counts else 32)
    out, rep = lqh.merge(head, body)
    V2, F2, perm = permuted_target(body, 11)
    out2, rep2 = lqh.merge(head, (V2, F2))
    assert rep.seam_mode == ("weld" if equal_counts else "strip") and rep2.seam_mode == rep.seam_mode
    assert rep2.source_reoriented != rep.source_reoriented
    assert rep2.moved_source_vertices == rep.moved_source_vertices
    # the same geometry: every source vertex lands at the same place
    np.testing.assert_allclose(out2.V[rep2.source_to_output], out.V[rep.source_to_output], atol=1e-12, rtol=0)
    # and the same surface: identical triangles as point triples, up to orientation
    tri = lambda o: sorted(map(tuple, np.round(np.sort(o.V[o.F].reshape(-1, 9).reshape(-1, 3, 3), axis=1)
                                               .reshape(-1, 9), 10)))
    assert tri(out) == tri(out2)


def test_principal_frame_makes_the_localized_merge_rotation_equivariant():
    # equal loop sizes: the correspondence is one to one and exact, so only the field is on trial
    # (for round loops of different sizes the twist of the match is decided by the sampled search)
    body, head = merge_demo_pair(n_theta_body=40, n_theta_head=40)
    R = rotation([1.0, -0.4, 0.7], 33.0)
    out, rep = lqh.merge(head, body)
    outR, repR = lqh.merge((head[0] @ R.T, head[1]), (body[0] @ R.T, body[1]))
    np.testing.assert_allclose(outR.V, out.V @ R.T, atol=1e-9)
    assert repR.moved_source_vertices == rep.moved_source_vertices
    # the paper's per-axis problems are not: in the xyz frame the rotated correction is another one
    from lqh.merge.merging import correction_field
    loop = boundary_loops(head[1], head[0])[0]
    D = np.tile([0.03, 0.02, -0.01], (len(loop), 1))
    gap = {}
    for frame in ("xyz", "principal"):
        U, _ = correction_field(head[0], head[1], loop, D, lam=5.0, frame=frame)
        UR, _ = correction_field(head[0] @ R.T, head[1], loop, D @ R.T, lam=5.0, frame=frame)
        gap[frame] = np.abs(UR - U @ R.T).max() / np.abs(D).max()
    assert gap["principal"] < 1e-9 and gap["xyz"] > 1e-2, gap


# ---------------------------------------------------------------- the demo pair


def test_demo_assets_are_reproducible_and_merge_cleanly(tmp_path):
    from lqh.core.demo import write_demo_assets
    for p in write_demo_assets(tmp_path, ["merge_body.obj", "merge_head.obj"]):
        assert p.read_bytes() == (ASSETS / p.name).read_bytes()
    head = lqh.read_mesh(ASSETS / "merge_head.obj")
    body = lqh.read_mesh(ASSETS / "merge_body.obj")
    assert len(head.V) + len(body.V) < 5000
    res = {}
    for field in ("localized", "harmonic"):
        out, rep = lqh.merge(head, body, field=field)
        check_stitched(out, rep, (body.V, body.F), closed=True)
        assert rep.flipped_faces == 0 and source_flips(head.V, out.V[rep.source_to_output], head.F) == 0
        res[field] = (out, rep)
    out, rep = res["localized"]
    moved = np.any(out.V[rep.source_to_output] != head.V, axis=1)
    # the localized correction leaves the face (nose, mouth: well above the neck) exactly where it was
    top = head.V[:, 2] > head.V[:, 2].min() + 0.45
    assert not moved[top].any() and top.sum() > len(head.V) // 2
    assert res["harmonic"][1].moved_source_vertices == len(head.V)


# ---------------------------------------------------------------- library errors


def open_cylinder():
    z = np.linspace(0, 1, 50)
    return revolution_surface(z, 0.3 + 0.1 * z, 24)


def test_merge_errors():
    body, head = merge_demo_pair()
    closed = lqh.icosphere(2)
    with pytest.raises(lqh.InputError, match="target mesh has no boundary loop"):
        lqh.merge(head, closed)
    with pytest.raises(lqh.InputError, match=r"source mesh has 2 boundary loops; pick one with --source-loop K "
                                             r"\(0: 24 vertices, length 2\.5\d*; 1: 24 vertices, length 1\.8"):
        lqh.merge(open_cylinder(), body)
    with pytest.raises(lqh.InputError, match=r"--source-loop 2 is out of range: the source mesh has 2 boundary loops"):
        lqh.merge(open_cylinder(), body, source_loop=2)
    with pytest.raises(lqh.InputError, match=r"--target-loop -1 is out of range"):
        lqh.merge(head, body, target_loop=-1)
    far = (head[0] + [0.0, 0.0, 3.0], head[1])
    with pytest.raises(lqh.InputError, match=r"too far apart.*limit 0\.5"):
        lqh.merge(far, body)
    out, rep = lqh.merge(far, body, max_distance=5.0)           # overridable
    assert rep.loop_distance > 0.5 and rep.boundary_loops == 0
    with pytest.raises(lqh.InputError, match="lam or radius, not both"):
        lqh.merge(head, body, lam=1.0, radius=0.1)
    with pytest.raises(lqh.InputError, match="harmonic field takes no lam"):
        lqh.merge(head, body, field="harmonic", lam=1.0)
    with pytest.raises(lqh.InputError, match="field must be one of"):
        lqh.merge(head, body, field="biharmonic")
    with pytest.raises(lqh.InputError, match="radius must be positive"):
        lqh.merge(head, body, radius=-1.0)


def test_open_cylinder_loop_choice_works():
    body, _ = merge_demo_pair()
    cyl = open_cylinder()
    loops = boundary_loops(cyl[1], cyl[0])
    assert len(loops) == 2 and cyl[0][loops[0], 2].max() > 0.99        # loop 0 is the wider top end
    tube = (cyl[0] * [0.8, 0.8, 1.0] + [0.0, 0.0, 2.0], cyl[1])       # its bottom end meets the neck
    out, rep = lqh.merge(tube, body, source_loop=1)
    assert rep.boundary_loops == 1 and rep.edge_manifold               # the tube's far end stays open


# ---------------------------------------------------------------- the command line


def run(capsys, *argv):
    try:
        code = main(list(argv))
    except SystemExit as exc:
        code = exc.code
    out = capsys.readouterr()
    return code, out.out, out.err


def test_cli_merge_json(tmp_path, capsys):
    out = tmp_path / "merged.obj"
    code, stdout, err = run(capsys, "merge", str(ASSETS / "merge_head.obj"), str(ASSETS / "merge_body.obj"),
                            "-o", str(out), "--json")
    assert code == 0, err
    info = json.loads(stdout)
    for key in ("source_vertices", "target_vertices", "output_vertices", "output_faces", "seam_max_gap",
                "edge_manifold", "boundary_loops", "moved_source_vertices", "max_correction", "field", "lam",
                "solve_seconds"):
        assert key in info
    m = lqh.read_mesh(out)
    assert (len(m.V), len(m.F)) == (info["output_vertices"], info["output_faces"])
    ref, rep = lqh.merge(lqh.read_mesh(ASSETS / "merge_head.obj"), lqh.read_mesh(ASSETS / "merge_body.obj"))
    np.testing.assert_array_equal(m.V, ref.V)
    assert info["field"] == "localized" and info["lam"] == rep.lam and info["boundary_loops"] == 0
    assert rep.flipped_faces == 0 and "warning" not in err           # a clean merge says nothing more


def test_cli_merge_warns_about_flipped_faces(tmp_path, capsys):
    """Found trying the CLI: two unrelated shapes aligned rigidly merged with 44 flipped faces, said only
    in --json. The result is written (it is what was asked for), with a warning line on stderr."""
    out = tmp_path / "merged.obj"
    args = ["merge", str(shared_mesh("hemisphere.obj")), str(shared_mesh("face.obj")), "--align", "rigid", "-o", str(out)]
    code, stdout, err = run(capsys, *args)
    assert code == 0 and out.exists()
    _, rep = lqh.merge(lqh.read_mesh(shared_mesh("hemisphere.obj")), lqh.read_mesh(shared_mesh("face.obj")),
                       align="rigid")
    assert rep.flipped_faces > 0
    assert err.strip().splitlines() == [f"lqh: warning: {rep.flipped_faces} faces of the merged mesh are flipped: "
                                        "these loops may not belong together (check --align and --source-loop "
                                        "/ --target-loop)"]
    code, stdout, err = run(capsys, *args, "--json")          # stdout stays one JSON object
    assert code == 0 and json.loads(stdout)["flipped_faces"] == rep.flipped_faces and "flipped" in err


@pytest.mark.parametrize("case,match", [
    ("closed", "target mesh has no boundary loop"),
    ("two_loops", "source mesh has 2 boundary loops; pick one with --source-loop K (0: 24 vertices, length"),
    ("out_of_range", "--source-loop 5 is out of range"),
    ("far", "too far apart"),
    ("harmonic_lam", "--field harmonic takes no --lam"),
    ("lam_and_radius", "not allowed with argument"),
    ("bad_ext", "unknown mesh file extension"),
])
def test_cli_merge_bad_input(tmp_path, capsys, case, match):
    body, head = merge_demo_pair()
    src, tgt = tmp_path / "src.obj", tmp_path / "tgt.obj"
    lqh.write_mesh(src, *head)
    lqh.write_mesh(tgt, *body)
    out = tmp_path / "out.obj"
    extra = []
    if case == "closed":
        lqh.write_mesh(tgt, *lqh.icosphere(2))
    elif case in ("two_loops", "out_of_range"):
        lqh.write_mesh(src, *open_cylinder())
        extra = ["--source-loop", "5"] if case == "out_of_range" else []
    elif case == "far":
        lqh.write_mesh(src, head[0] + [0, 0, 3.0], head[1])
    elif case == "harmonic_lam":
        extra = ["--field", "harmonic", "--lam", "1"]
    elif case == "lam_and_radius":
        extra = ["--lam", "1", "--radius", "0.1"]
    elif case == "bad_ext":
        out = tmp_path / "out.xyz"
    code, stdout, err = run(capsys, "merge", str(src), str(tgt), "-o", str(out), *extra)
    assert code == 2
    assert match in err and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1
    assert not out.exists()
    if case == "far":                                           # the threshold is overridable
        code, _, err = run(capsys, "merge", str(src), str(tgt), "-o", str(out), "--max-distance", "5")
        assert code == 0, err
        assert out.exists()


def test_rigid_alignment_lets_loops_far_apart_merge():
    """Found trying the CLI: with align="rigid" the distance check must measure the aligned loops
    (the mismatch the correction has to absorb), not the loops as they were placed."""
    src = lqh.read_mesh(shared_mesh("hemisphere.obj"))
    target = loop_partner(src.V, src.F)
    far = (src.V + [0.0, 0.0, 5.0], src.F)
    with pytest.raises(InputError, match="too far apart"):
        lqh.merge(far, target)
    out, rep = lqh.merge(far, target, align="rigid")
    ref, rep0 = lqh.merge((src.V, src.F), target, align="rigid")
    assert rep.boundary_loops == 0 and rep.edge_manifold and rep.flipped_faces == 0
    assert rep.loop_distance == pytest.approx(rep0.loop_distance, rel=0.05)   # measured after the alignment
    # the same merge as from near by; the rigid fit of loops of different counts is sampled (its
    # twist is settled to ~1e-3 of the loop length), so the two agree to that, not to rounding
    loop_len = 2 * np.pi
    np.testing.assert_allclose(out.V, ref.V, atol=1e-3 * loop_len)
