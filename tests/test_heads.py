"""Both shipped heads: the ICT head asset, the iBUG-68 maps and the identity bases."""

import pathlib

import numpy as np
import pytest
import scipy.sparse
import scipy.sparse.csgraph

from kabuki_jax.face import (
    DEFAULT_HEAD,
    FDP_TABLE,
    HEADS,
    IBUG68_TO_MPEG4,
    FaceModel,
    IdentityBasis,
    load_head,
)
from kabuki_jax.shape import (
    IBUG68_MIRROR,
    IBUG68_OUTLINE,
    IBUG68_PLANE,
    LANDMARK_SPREAD,
    LANDMARK_STD,
)

DATA = pathlib.Path(__file__).resolve().parent.parent / "kabuki_jax" / "face" / "data"


@pytest.fixture(scope="module", params=sorted(HEADS))
def head(request) -> FaceModel:
    return load_head(request.param)


def pos(head, name):
    return head.vertices[head.fdp[name]].astype(np.float64)


def test_package_data_is_small():
    total = sum(f.stat().st_size for f in DATA.iterdir())
    assert total < 25e6


def test_unknown_head():
    with pytest.raises(ValueError, match="unknown head 'candide'"):
        load_head("candide")


def test_load_is_cached(head):
    assert load_head(head.name) is head


def test_the_default_head_is_read_when_called(monkeypatch):
    import kabuki_jax.face._model as model

    assert load_head() is load_head(DEFAULT_HEAD) is load_head("ict")
    # Read at each call (not bound once, nor cached): conftest's makehuman_default relies on it.
    monkeypatch.setattr(model, "DEFAULT_HEAD", "makehuman")
    assert load_head() is load_head("makehuman")


def test_synthetic_faces_need_a_head_with_shape_targets():
    from kabuki_jax.collection import synthetic_collection

    with pytest.raises(ValueError, match="'ict' has no identity shape targets"):
        synthetic_collection(2, head=load_head("ict"))
    assert len(synthetic_collection(2)[0].points.names) > 10  # the MakeHuman head by default


def test_mirror_is_geometric_involution(head):
    m, v = head.mirror, head.vertices
    np.testing.assert_array_equal(m[m], np.arange(len(m)))
    np.testing.assert_allclose(v[m, 0], -v[:, 0], atol=1e-7)
    np.testing.assert_allclose(v[m, 1:], v[:, 1:], atol=1e-7)
    for mask in head.parts.values():
        np.testing.assert_array_equal(mask[m], mask)


def test_fdp_mirror_pairs_and_plane(head):
    for left, right in head.mirror_pairs:
        assert head.fdp[right] == head.mirror[head.fdp[left]]
        assert pos(head, left)[0] > 0 > pos(head, right)[0], left
    for name, info in FDP_TABLE.items():
        if info.plane and name in head.fdp and name not in ("9.8", "9.9"):  # incisors
            assert pos(head, name)[0] == 0.0, name


def test_fdp_layout(head):
    # Anatomy, independent of how the points were placed.
    assert pos(head, "11.4")[1] > pos(head, "11.1")[1] > pos(head, "4.3")[1]
    assert pos(head, "4.3")[1] > pos(head, "3.1")[1] > pos(head, "3.3")[1]
    assert pos(head, "3.3")[1] > pos(head, "9.3")[1] > pos(head, "9.15")[1]
    assert pos(head, "9.15")[1] > pos(head, "8.1")[1] > pos(head, "2.2")[1]
    assert pos(head, "2.3")[1] > pos(head, "8.2")[1] > pos(head, "2.10")[1] > pos(head, "2.1")[1]
    assert pos(head, "3.7")[0] > pos(head, "3.5")[0] > pos(head, "3.11")[0] > 0
    assert pos(head, "8.3")[0] > 0.015 and pos(head, "2.4")[0] > 0.015
    assert pos(head, "10.1")[0] > pos(head, "3.7")[0]
    # The ear: its top near eye level, 5-7.5 cm above the lobe, top, back and lobe apart.
    assert pos(head, "10.1")[1] > pos(head, "3.5")[1] - 0.008
    assert 0.05 < pos(head, "10.1")[1] - pos(head, "10.5")[1] < 0.075
    assert pos(head, "10.3")[2] < min(pos(head, "10.1")[2], pos(head, "10.5")[2])
    for a, b in (("10.1", "10.3"), ("10.3", "10.5"), ("10.1", "10.5")):
        assert np.linalg.norm(pos(head, a) - pos(head, b)) > 0.015, (a, b)
    # 10.9, the upper contact point of ear and face, where the helix leaves the head: near the
    # ear's top and in front of it (the ICT head's used to sit in the concha, 14 mm below 10.1
    # and 6 mm in front; its deformation then missed the Sharaku print's held-out points:
    # 0.90× the rigid error, 0.46× now, test_sharaku_points).
    ear_height = pos(head, "10.1")[1] - pos(head, "10.5")[1]
    assert pos(head, "10.1")[1] - pos(head, "10.9")[1] < ear_height / 5
    assert pos(head, "10.9")[2] - pos(head, "10.1")[2] > 0.008
    skin = head.vertices[head.parts["skin"]]
    assert pos(head, "9.3")[2] == pytest.approx(skin[:, 2].max(), abs=2e-3)
    height = pos(head, "11.4")[1] - pos(head, "2.1")[1]
    assert 0.20 < height < 0.26
    # Origin between the ears at eye height.
    assert abs(pos(head, "3.5")[1]) < 0.004
    assert abs(0.5 * (pos(head, "10.7")[2] + pos(head, "10.9")[2])) < 0.01


def test_ibug68_map(head):
    lm = head.ibug68
    assert lm.shape == (68,) and lm.dtype == np.int32
    v = head.vertices[lm].astype(np.float64)
    for i, j in IBUG68_MIRROR.items():
        if i == j:
            assert v[i - 1, 0] == 0.0, i
        else:
            assert lm[j - 1] == head.mirror[lm[i - 1]], i
    # iBUG numbers run from the subject's right: point 1 (jaw) and 37 (eye) are at x < 0.
    assert v[0, 0] < 0 < v[16, 0] and v[36, 0] < 0 < v[45, 0]
    assert set(IBUG68_OUTLINE) == set(range(1, 18)) and 9 in IBUG68_PLANE
    # The crosswalk points and the FDPs agree within 1 cm on both heads (exactly on MakeHuman).
    for num, name in IBUG68_TO_MPEG4.items():
        assert np.linalg.norm(v[num - 1] - pos(head, name)) < 0.01, (num, name)
    # Rows in anatomical order: brows above eyes above nose tip above mouth above chin.
    assert v[19, 1] > v[37, 1] > v[30, 1] > v[51, 1] > v[57, 1] > v[8, 1]


def test_identity_basis(head):
    basis = head.identity
    assert isinstance(basis, IdentityBasis)
    k, n = basis.modes.shape[:2]
    assert k == 100 and n == len(head.vertices)
    rms = np.sqrt((basis.modes[:, head.parts["skin"]] ** 2).sum(-1).mean(-1))
    np.testing.assert_allclose(rms, 1.0, rtol=2e-3)
    # Millimetres: the first mode of a face scan PCA moves the skin by a few mm RMS.
    assert 1e-3 < basis.std[0] < 1e-2 and basis.std[-1] < basis.std[0] / 10
    assert basis.truncated(10).modes.shape == (10, n, 3)
    with pytest.raises(ValueError, match="k must be"):
        basis.truncated(0)


def test_identity_basis_validates():
    with pytest.raises(ValueError, match="modes must have shape"):
        IdentityBasis(np.zeros((2, 3)), np.ones(2))
    with pytest.raises(ValueError, match="std must have shape"):
        IdentityBasis(np.zeros((2, 4, 3)), np.ones(3))
    with pytest.raises(ValueError, match="std must be finite"):
        IdentityBasis(np.zeros((2, 4, 3)), np.array([1.0, 0.0]))


def test_face_model_checks_identity_and_ibug():
    h = load_head("makehuman")
    import dataclasses

    with pytest.raises(ValueError, match="identity must be an IdentityBasis"):
        dataclasses.replace(h, identity=np.zeros(3))
    with pytest.raises(ValueError, match="identity modes must have"):
        dataclasses.replace(h, identity=IdentityBasis(np.zeros((1, 4, 3)), np.ones(1)))
    with pytest.raises(ValueError, match="ibug68 must be"):
        dataclasses.replace(h, ibug68=np.zeros(67, int))


def uv_cover(uvs, faces, size=512, margin=0.05):
    """How many triangles hold each texel centre of a ``size``² texture, strictly inside
    (every barycentric coordinate > ``margin``, so neighbours sharing an edge count once)."""
    count = np.zeros((size, size), np.int32)
    for a, b, c in uvs[faces].astype(np.float64) * size - 0.5:
        T = np.array([b - a, c - a]).T
        if abs(np.linalg.det(T)) < 1e-12:
            continue
        lo = np.clip(np.floor(np.minimum(np.minimum(a, b), c)).astype(int), 0, size - 1)
        hi = np.clip(np.ceil(np.maximum(np.maximum(a, b), c)).astype(int), 0, size - 1)
        xs, ys = np.meshgrid(np.arange(lo[0], hi[0] + 1), np.arange(lo[1], hi[1] + 1))
        lam = np.linalg.solve(T, (np.c_[xs.ravel(), ys.ravel()] - a).T).T
        inside = np.all(np.c_[1 - lam.sum(1), lam] > margin, axis=1)
        count[ys.ravel()[inside], xs.ravel()[inside]] += 1
    return count


def test_uv_islands_lie_in_one_atlas_and_do_not_overlap(head):
    """The texture bake writes one [0, 1]² atlas: a texel held by two triangles takes the
    colour of one of them only. The skin (and the teeth) hold each texel once; the eyes, the
    skin and the teeth hold disjoint texels, and so does each connected piece of an eye (the
    ICT eyeball's sclera with its cornea, and the iris behind it, in three pieces), which
    holds its texels once but for folds behind the cornea (the ICT iris: 83 of its 8,713
    texels at 512²)."""
    uv, f = head.uvs, head.faces
    assert uv.min() >= 0.0 and uv.max() <= 1.0
    islands = {}
    for name, part in head.parts.items():
        tri = f[part[f].all(1)]
        if name == "eyes":
            pieces = scipy.sparse.coo_matrix(
                (np.ones(tri.size), (np.repeat(np.arange(len(tri)), 3), tri.ravel()))
            ).tocsr()
            n, piece = scipy.sparse.csgraph.connected_components(pieces @ pieces.T)
            assert n >= 4, n  # two pieces or more per eye
            for k in range(n):
                cover = uv_cover(uv, tri[piece == k])
                assert (cover > 1).sum() <= 0.01 * (cover > 0).sum(), f"eye piece {k}"
                islands[f"eye piece {k}"] = cover > 0
        elif len(tri):
            cover = uv_cover(uv, tri)
            assert cover.max() <= 1, f"{name}: {int((cover > 1).sum())} texels held twice"
            islands[name] = cover > 0
    names = sorted(islands)
    for i, a in enumerate(names):
        for b in names[i + 1 :]:
            both = int((islands[a] & islands[b]).sum())
            assert both == 0, f"{head.name}: {a} and {b} share {both} texels"


def test_ict_head_specifics():
    h = load_head("ict")
    assert 10_000 < len(h.vertices) < 20_000
    assert h.shape_targets == {} or len(h.shape_targets) == 0
    # The ICT expressions under ARKit names; the subject's left shapes act at x > 0.
    for name in ("eyeBlinkLeft", "mouthSmileLeft", "browOuterUpLeft"):
        d = np.linalg.norm(h.blend_shapes[name], axis=1)
        assert h.vertices[d > 0.2 * d.max(), 0].mean() > 0.01, name
    np.testing.assert_allclose(
        h.blend_shapes["browInnerUp"],
        h.blend_shapes["browInnerUpLeft"] + h.blend_shapes["browInnerUpRight"],
        atol=1e-5,  # each is rounded to float16 on its own
    )
    jaw = h.blend_shapes["jawOpen"][h.fdp["2.1"]]
    assert jaw[1] < -0.01  # opening the jaw lowers the chin
    assert (DATA / "LICENSE_ICT.md").read_text().count("MIT") >= 1


def test_the_heads_landmark_disagreement():
    """The default IdentitySettings.landmark_std (shape.LANDMARK_STD): the two heads' 19
    crosswalk points after a least-squares similarity (Umeyama) differ by 4.2 mm RMS per
    coordinate."""
    names = list(IBUG68_TO_MPEG4.values())
    mh, ict = load_head("makehuman"), load_head("ict")
    a = np.array([pos(mh, n) for n in names])
    b = np.array([pos(ict, n) for n in names])
    ma, mb = a.mean(0), b.mean(0)
    u, s, vt = np.linalg.svd((b - mb).T @ (a - ma))
    d = np.diag([1.0, 1.0, np.sign(np.linalg.det(u @ vt))])
    k = np.trace(np.diag(s) @ d) / np.sum((a - ma) ** 2)
    moved = k * (a - ma) @ (u @ d @ vt).T + mb
    assert np.sqrt(np.mean((moved - b) ** 2)) == pytest.approx(LANDMARK_STD, abs=5e-5)
    # Each point's own (shape.LANDMARK_SPREAD): its distance per coordinate, equal on both
    # sides, 0.9 mm (inner lower lip) to 7.6 mm (inner brows).
    own = np.linalg.norm(moved - b, axis=1) / np.sqrt(3)
    assert sorted(LANDMARK_SPREAD) == sorted(names)
    table = np.array([LANDMARK_SPREAD[n] for n in names])
    np.testing.assert_allclose(table, own, atol=1e-5)
    assert np.sqrt(np.mean(table**2)) == pytest.approx(LANDMARK_STD, abs=5e-5)
    mirror = {n: IBUG68_TO_MPEG4[IBUG68_MIRROR[k]] for k, n in IBUG68_TO_MPEG4.items()}
    assert all(LANDMARK_SPREAD[n] == LANDMARK_SPREAD[m] for n, m in mirror.items())
