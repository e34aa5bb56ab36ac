"""Stability where methods fail: edges, grazing rays, back faces, degenerate lights and
materials, broken meshes, large coordinates, a camera inside an object, determinism.

Each test derives the right answer itself (docs/accuracy.md explains the choices).
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
import trimesh
from _helpers_accuracy import accuracy, assert_targets, lit_sphere_scene, translated
from conftest import SCENES, assert_finite, assert_same_frame

import raycaster
from raycaster import (
    Box,
    Camera,
    Cylinder,
    ImageSettings,
    Light,
    Material,
    Mesh,
    Plane,
    Scene,
    SceneError,
    SceneObject,
    Sphere,
)
from raycaster.accel import Accelerator
from raycaster.imagediff import compare_arrays
from raycaster.meshes import load_mesh
from raycaster.reference import intersect, outline_distance_mask, render_reference
from raycaster.scene import object_tolerance
from raycaster.shading import phong_model
from raycaster.shapes import FLAT, TriangleSet
from raycaster.transform import rotate

GREY = Material(ambient=(0.2, 0.2, 0.2), diffuse=(0.6, 0.6, 0.6), specular=(0.4, 0.4, 0.4), shininess=20, name="grey")


def _mesh_object(vertices, faces, normals=None, name="mesh") -> SceneObject:
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int32)
    tris = TriangleSet(
        vertices=vertices,
        faces=faces,
        normals=np.zeros_like(vertices) if normals is None else np.asarray(normals, dtype=np.float64),
        part=np.full(faces.shape[0], FLAT, np.int8),
        flat=normals is None,
    )
    return SceneObject(Mesh(triangles=tris), material="grey", name=name)


# --- Edges and vertices of closed meshes ------------------------------------------------------


def _front_targets(mesh: trimesh.Trimesh, facing: np.ndarray):
    """Points on edges whose two faces both face the camera, and vertices all of whose faces do."""
    v = mesh.vertices
    adj = mesh.face_adjacency
    edges = mesh.face_adjacency_edges[facing[adj[:, 0]] & facing[adj[:, 1]]]
    s = np.linspace(0.05, 0.95, 19)[None, :, None]
    on_edges = (v[edges[:, 0]][:, None] * (1 - s) + v[edges[:, 1]][:, None] * s).reshape(-1, 3)
    inner = np.array([facing[row[row >= 0]].all() for row in mesh.vertex_faces])
    return on_edges, v[inner]


CLOSED_MESHES = {
    "icosphere": lambda: trimesh.creation.icosphere(subdivisions=3),
    "box": lambda: trimesh.creation.box(extents=(1.0, 1.0, 1.0)),
}


@pytest.mark.parametrize("name", sorted(CLOSED_MESHES))
def test_rays_through_shared_edges_all_hit_the_front(name):
    """Robust mode (the default): a ray aimed exactly at a shared edge of a closed mesh
    hits the front at the distance to the aimed point, never slips to the back."""
    mesh = CLOSED_MESHES[name]()
    checked = 0
    for trial in range(4):
        r = rotate(np.random.default_rng(trial).normal(size=3), 37.0 * (trial + 1))[:3, :3]
        verts = np.asarray(mesh.vertices @ r.T, dtype=np.float32).astype(np.float64)  # exact in float32
        turned = trimesh.Trimesh(verts, mesh.faces, process=False)
        eye = np.array([0.3, -0.2, 3.7])
        to_eye = eye - turned.triangles_center
        # Faces well turned to the eye (cosine > 0.2): at grazing angles a float32 ray's
        # tiny sideways error becomes a large error in t.
        facing = np.einsum("ij,ij->i", turned.face_normals, to_eye) > 0.2 * np.linalg.norm(to_eye, axis=1)
        on_edges, _ = _front_targets(turned, facing)
        accel = Accelerator([((verts - eye).astype(np.float32), mesh.faces.astype(np.int32))], robust=True)
        d = on_edges - eye
        dist = np.linalg.norm(d, axis=1)
        hits = accel.intersect(np.zeros_like(d), d / dist[:, None])
        assert hits.mask.all()
        np.testing.assert_allclose(hits.t, dist, rtol=1e-5)
        checked += len(dist)
    assert checked > 200


def test_rays_through_shared_vertices():
    """Orthographic rays exactly through a vertex (no rounding of the ray: it runs along -z
    from (x, y, 10) and the vertex is float32). For the box, every one hits the front.
    For the icosphere, Embree's robust mode is watertight on edges but not quite at
    vertices: we measured 1 vertex in 2943 (over 10 rotations) where the ray slips
    through to the back face; exact rational arithmetic on the same float32 inputs
    says the ray does hit one triangle of the fan. Pin that rate, not zero."""
    slipped = total = 0
    for name, make in CLOSED_MESHES.items():
        mesh = make()
        for trial in range(10):
            r = rotate(np.random.default_rng(100 + trial).normal(size=3), 23.0 + 31.0 * trial)[:3, :3]
            verts = np.asarray(mesh.vertices @ r.T, dtype=np.float32).astype(np.float64)
            turned = trimesh.Trimesh(verts, mesh.faces, process=False)
            facing = turned.face_normals[:, 2] > 1e-3
            _, at_vertices = _front_targets(turned, facing)
            if len(at_vertices) == 0:
                continue
            accel = Accelerator([(verts.astype(np.float32), mesh.faces.astype(np.int32))], robust=True)
            origins = at_vertices.copy()
            origins[:, 2] = 10.0
            hits = accel.intersect(origins, np.tile([0.0, 0.0, -1.0], (len(origins), 1)))
            right = hits.mask & (np.abs(hits.t - (10.0 - at_vertices[:, 2])) < 1e-5)
            if name == "box":
                assert right.all()
            else:
                # A slipped ray still hits the mesh (the back), so the result is finite.
                assert hits.mask.all()
                slipped += int((~right).sum())
            total += len(origins)
    assert total > 1000
    # 0.2 %: the measured 1 in 2943 (0.034 %) with six times the room, as a rate
    # (a different Embree build or CPU may slip at other vertices), not a count.
    assert slipped <= 0.002 * total, f"{slipped} of {total} vertex rays slipped through"


# --- Grazing rays and silhouettes -------------------------------------------------------------


def test_tangent_rays_hit_or_miss_never_nan():
    scene = lit_sphere_scene(eye=(0.0, 0.0, 5.0), width=160, height=120)
    prep = raycaster.prepare(scene)
    tol = object_tolerance(scene, scene.objects[0], 160, 120)
    distance, r = 5.0, 1.0
    outcomes = {}
    for ratio in (1.0 - 2.0 * tol, 1.0 - 1e-9, 1.0, 1.0 + 1e-9, 1.0 + 1e-6):
        b = ratio * r  # impact parameter: distance from the centre to the ray's line
        beta = math.asin(b / distance)
        hits = []
        for phi in np.linspace(0.0, 2.0 * math.pi, 24, endpoint=False):
            d = np.array([math.sin(beta) * math.cos(phi), math.sin(beta) * math.sin(phi), -math.cos(beta)])
            res = raycaster.shade_ray(scene, scene.camera.eye, d, prepared=prep)
            assert np.isfinite(res.color).all()
            if res.hit:
                # On the true sphere, between the two roots of the exact intersection.
                half_chord = math.sqrt(max(r * r - b * b, 0.0))
                mid = math.sqrt(distance**2 - b * b)
                assert mid - half_chord - 1e-6 <= res.t <= mid + half_chord + 1e-6
                assert np.linalg.norm(res.point) == pytest.approx(r, abs=1e-9)
                assert np.linalg.norm(res.normal) == pytest.approx(1.0, abs=1e-12)
            else:
                np.testing.assert_array_equal(res.color, scene.image.background)
            hits.append(res.hit)
        outcomes[ratio] = np.mean(hits)
    # The triangles lie inside the sphere, within the tolerance of it: rays that pass
    # deeper than that must hit; rays outside the sphere must miss.
    assert outcomes[1.0 - 2.0 * tol] == 1.0
    assert outcomes[1.0 + 1e-9] == 0.0 and outcomes[1.0 + 1e-6] == 0.0


def test_silhouette_flips_are_few_and_on_the_outline():
    scene = lit_sphere_scene(eye=(0.0, 0.4, 4.0))
    frame = raycaster.render(scene, 240, 180)
    ref, labels = render_reference(scene, 240, 180)
    flipped = (frame.alpha > 0) != (ref.alpha > 0)
    outline = ~outline_distance_mask(labels, margin=0)
    # Stated allowance: at most 10 % of the outline pixels flip, and only there.
    assert flipped.sum() <= 0.10 * outline.sum(), (flipped.sum(), outline.sum())
    assert not (flipped & ~outline).any()


# --- Back faces -------------------------------------------------------------------------------


def _expected_phong(p, n, eye, light_pos, mat, light):
    """The lecture's model for one point light, written out again (kc = 1, no spot)."""
    s = light_pos - p
    s /= np.linalg.norm(s, axis=1, keepdims=True)
    v = eye - p
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    n_s = np.einsum("ij,ij->i", n, s)
    r = 2 * n_s[:, None] * n - s
    spec = np.where(n_s > 0, np.clip(np.einsum("ij,ij->i", r, v), 0, 1), 0) ** mat.shininess
    return (
        mat.ambient * light.ambient
        + np.maximum(n_s, 0)[:, None] * mat.diffuse * light.diffuse
        + spec[:, None] * mat.specular * light.specular
    )


def test_open_quad_seen_from_behind_is_two_sided():
    quad = _mesh_object([(-1, -1, 0), (1, -1, 0), (1, 1, 0), (-1, 1, 0)], [(0, 1, 2), (0, 2, 3)])
    light = Light("point", position=(0.7, 0.9, -3.0), ambient=(0.3, 0.3, 0.3), diffuse=(1, 1, 1), specular=(1, 1, 1))
    eye = np.array([0.2, -0.1, -4.0])  # behind: the quad's winding faces +z
    scene = Scene(
        image=ImageSettings(width=96, height=96),
        camera=Camera(eye=eye, look_at=(0, 0, 0), fov_deg=40),
        materials={"grey": GREY},
        lights=[light],
        objects=[quad],
    )
    frame = raycaster.render(scene)
    hit = frame.alpha > 0
    assert hit.mean() > 0.2
    rows, cols = np.nonzero(hit)
    o, d = scene.camera.generate_rays(rows + 0.5, cols + 0.5, 96, 96)
    t = -o[:, 2] / d[:, 2]  # the plane z = 0
    p = o + t[:, None] * d
    n = np.tile([0.0, 0.0, -1.0], (len(p), 1))  # turned towards the viewer
    expected = _expected_phong(p, n, eye, light.position, GREY, light)
    assert_finite(frame.color)
    np.testing.assert_allclose(frame.color[rows, cols], expected, atol=1e-5)
    assert frame.diffuse[hit].max() > 0.3  # lit from behind, like a front face


def test_open_cylinder_inside_matches_reference():
    # Looking into a tube without caps: the inner wall is seen, lit as two-sided.
    scene = lit_sphere_scene(eye=(0.0, 3.0, 2.0))
    scene.objects = [SceneObject(Cylinder(base=(0, -1, 0), top=(0, 1, 0), radius=1, capped=False), material="m")]
    scene.camera = Camera(eye=(0.0, 3.5, 1.2), look_at=(0, 0, 0), fov_deg=40)
    acc, _ = accuracy(scene, 200, 150)
    assert_targets(acc, "open cylinder")


# --- Lights in awkward places -----------------------------------------------------------------


def _plane_scene(light: Light, eye, look_at=(0, 0, 0), up=(0, 1, 0), size=(97, 73)) -> Scene:
    return Scene(
        image=ImageSettings(width=size[0], height=size[1]),
        camera=Camera(eye=eye, look_at=look_at, up=up, fov_deg=50),
        materials={"grey": GREY},
        lights=[light],
        objects=[SceneObject(Plane(point=(0, 0, 0), normal=(0, 1, 0), size=10), material="grey")],
    )


def test_light_behind_the_surface_gives_ambient_only():
    # The light is below the plane, at L = (-2, -3, 0). Its mirror image L' = (-2, 3, 0)
    # would put a highlight at the origin for an eye along r' = (2, 3, 0) / sqrt(13):
    # the camera sits there. Right answer: s.n < 0 everywhere, so ambient only.
    light = Light("point", position=(-2, -3, 0), ambient=(0.3, 0.3, 0.3), diffuse=(1, 1, 1), specular=(1, 1, 1))
    eye = 6.0 * np.array([2.0, 3.0, 0.0]) / math.sqrt(13.0)
    frame = raycaster.render(_plane_scene(light, eye))
    hit = frame.alpha > 0
    assert hit.mean() > 0.3
    assert_finite(frame.color)
    assert np.all(frame.diffuse == 0) and np.all(frame.specular == 0)
    np.testing.assert_allclose(frame.color[hit], np.broadcast_to(GREY.ambient * 0.3, (hit.sum(), 3)), rtol=1e-6)


def test_light_on_the_surface_clamps_attenuation():
    """A light on a plane, with kc = 0 (f = 1 / d^2 unclamped): s lies in the plane, so
    there is no diffuse or specular anywhere, and at the point under the light (d = 0)
    nothing divides by zero."""
    light = Light("point", position=(0, 0, 0), ambient=(0.3, 0.3, 0.3), diffuse=(1, 1, 1), specular=(1, 1, 1),
                  attenuation=(0, 0, 1))  # fmt: skip
    # Odd size and a camera straight above: the centre pixel's ray hits the light's point exactly.
    frame = raycaster.render(_plane_scene(light, eye=(0, 5, 0), up=(0, 0, -1)))
    assert_finite(frame.color, frame.diffuse, frame.specular)
    assert frame.depth[36, 48] == 5.0
    # Not exactly 0: a flat hit's t is Embree's float32, so p_y is off by ~ 5 x 2^-24,
    # and s.n by that over the distance to the light.
    assert frame.diffuse.max() < 1e-5 and frame.specular.max() < 1e-5
    np.testing.assert_allclose(frame.color[36, 48], GREY.ambient * 0.3, rtol=1e-6)


def test_light_on_a_concave_surface_clamps_attenuation():
    """Eye at the centre of a unit sphere, light on its wall at L = (0, 0, -1), kc = 0,
    kq = 1. The ray along unit d meets the wall at p = d, at angle theta = acos(-d_z) from
    L; p is d = 2 sin(theta / 2) from the light and, seen from inside, s makes the angle
    theta / 2 with the tangent plane, so the diffuse term is
    rho_d I_d sin(theta / 2) min(1, 1 / d^2): the clamp holds it to 1 / d^2 <= 1 ... and
    at the pixel whose ray ends on the light (d = 0), only ambient."""
    mat = Material(ambient=(0.1, 0.1, 0.1), diffuse=(0.8, 0.8, 0.8), name="m")
    light = Light("point", position=(0, 0, -1), ambient=(1, 1, 1), diffuse=(1, 1, 1), attenuation=(0, 0, 1))
    scene = Scene(
        image=ImageSettings(width=81, height=81),
        camera=Camera(eye=(0, 0, 0), look_at=(0, 0, -1), fov_deg=140),
        materials={"m": mat},
        lights=[light],
        objects=[SceneObject(Sphere(radius=1.0), material="m")],
    )
    frame = raycaster.render(scene)
    assert_finite(frame.color, frame.diffuse)
    rows, cols = np.mgrid[0:81, 0:81]
    _, d = scene.camera.generate_rays(rows.ravel() + 0.5, cols.ravel() + 0.5, 81, 81)
    half = np.arccos(np.clip(-d[:, 2], -1, 1)) / 2
    dist = 2 * np.sin(half)
    with np.errstate(divide="ignore"):
        expected = 0.8 * np.sin(half) * np.minimum(1.0, 1.0 / dist**2)
    np.testing.assert_allclose(frame.diffuse[..., 0].ravel(), expected, atol=1e-5)
    np.testing.assert_allclose(frame.color[40, 40], [0.1, 0.1, 0.1], atol=1e-7)  # the ray that ends on the light
    assert (dist < 1).any() and (dist > 1).any()  # both sides of the clamp are in view


# --- Shininess at its limits ------------------------------------------------------------------


def test_highlight_shrinks_monotonically_with_shininess():
    speculars = []
    for alpha in (1e-3, 1.0, 10.0, 100.0, 1e4, 1e6):
        scene = lit_sphere_scene(eye=(0, 0, 4), shininess=alpha)
        frame = raycaster.render(scene, 120, 90)
        assert_finite(frame.color, frame.specular)
        speculars.append(frame.specular[..., 0].astype(np.float64))
    # phong in [0, 1] does not depend on alpha, and x^alpha falls as alpha grows:
    # pixel by pixel, and so the highlight's area, never grows.
    for a, b in itertools.pairwise(speculars):
        assert np.all(b <= a + 1e-7)
    areas = [int((s > 1e-3).sum()) for s in speculars]
    # The highlight is where (r.v)^alpha > 1e-3, an angle of about sqrt(2 ln(1000) / alpha)
    # about the mirror direction, so its area goes as 1 / alpha: alpha = 1e-3 lights
    # (nearly) the whole lit side and alpha = 1e4 a few pixels. 4x is a floor far below that.
    assert all(x >= y for x, y in itertools.pairwise(areas)) and areas[0] > 4 * max(areas[-2], 1), areas


def test_dot_product_just_above_one_in_float32_cannot_blow_up():
    # Find a float32 unit vector whose squared length rounds above 1: with n = s = v equal
    # to it, r.v = 2 (n.s)^2 - n.s > 1 in float32, and unclamped, (r.v)^alpha would grow
    # without bound as alpha does.
    rng = np.random.default_rng(7)
    for _ in range(1000):
        u = rng.normal(size=(1, 3)).astype(np.float32)
        u /= np.linalg.norm(u)
        n_s = np.einsum("ij,ij->i", u, u)
        r = 2.0 * n_s[:, None] * u - u
        if np.einsum("ij,ij->i", r, u)[0] > 1.0:
            break
    else:
        pytest.fail("no float32 vector with r.v > 1 found")
    light = Light("point", position=u[0].astype(np.float64), diffuse=(1, 1, 1), specular=(1, 1, 1))
    points = np.zeros((1, 3), np.float32)
    one = np.ones((1, 3), np.float32)
    for alpha in (1e6, 1e9):
        _, _, specular, terms = phong_model(
            points, u, u, 0 * one, 0 * one, one, np.array([alpha], np.float32), [light], keep_terms=True
        )
        assert terms[0].r_dot_v[0] > 1.0  # the premise
        assert np.isfinite(specular).all() and specular.max() <= 1.0


# --- Broken meshes ----------------------------------------------------------------------------


def test_degenerate_and_duplicate_triangles_are_dropped(tmp_path):
    path = tmp_path / "bad.obj"
    path.write_text(
        "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 2 0 0\n"
        "f 1 2 3\n"  # the one good triangle
        "f 1 2 4\n"  # collinear: zero area
        "f 1 1 3\n"  # a repeated vertex
        "f 1 3 2\n"  # the first again, wound the other way
        "f 1 2 3\n"  # the first again
    )
    tris = load_mesh(path, normals="flat", where="objects[0].file")
    assert tris.faces.tolist() == [[0, 1, 2]]


def test_zero_length_normals_fall_back_to_the_face_normal(tmp_path):
    path = tmp_path / "zero_normals.obj"
    path.write_text("v -1 -1 0\nv 1 -1 0\nv 0 1 0\nvn 0 0 0\nf 1//1 2//1 3//1\n")
    tris = load_mesh(path, where="objects[0].file")
    mesh = SceneObject(Mesh(path=path, triangles=tris), material="m")
    # A directional light straight down -z onto the triangle's front: s.n = 1 exactly.
    mat = Material(ambient=(0.1, 0.1, 0.1), diffuse=(0.5, 0.4, 0.3), name="m")
    scene = Scene(
        image=ImageSettings(width=64, height=64),
        camera=Camera(eye=(0, 0, 4), fov_deg=40),
        materials={"m": mat},
        lights=[Light("directional", direction=(0, 0, -1), ambient=(1, 1, 1), diffuse=(1, 1, 1))],
        objects=[mesh],
    )
    frame = raycaster.render(scene)
    hit = frame.alpha > 0
    assert hit.sum() > 100
    assert_finite(frame.color)
    np.testing.assert_allclose(frame.color[hit], np.broadcast_to([0.6, 0.5, 0.4], (hit.sum(), 3)), rtol=1e-6)


@pytest.mark.parametrize("bad", ["nan", "inf", "-inf"])
def test_non_finite_vertices_name_the_mesh_file(tmp_path, bad):
    (tmp_path / "broken.obj").write_text(f"v 0 0 0\nv 1 0 0\nv {bad} 1 0\nf 1 2 3\n")
    scene = tmp_path / "scene.toml"
    scene.write_text(
        '[camera]\neye = [0, 0, 5]\nlook_at = [0, 0, 0]\nfov = 40\n\n[[objects]]\nshape = "mesh"\nfile = "broken.obj"\n'
    )
    with pytest.raises(SceneError, match=r"broken\.obj.*(NaN|infinite)"):
        raycaster.load_scene(scene)


def test_degenerate_triangles_given_directly_shade_finitely():
    # Bypassing the loader's checks: a zero-area triangle and a duplicate reach Embree.
    verts = [(-1, -1, 0), (1, -1, 0), (0, 1, 0), (2, 2, 0)]
    obj = _mesh_object(verts, [(0, 1, 2), (0, 1, 1), (0, 1, 2), (0, 0, 0)])
    scene = Scene(
        image=ImageSettings(width=48, height=48),
        camera=Camera(eye=(0, 0, 4), fov_deg=40),
        materials={"grey": GREY},
        lights=[Light("point", position=(1, 2, 4), ambient=(1, 1, 1), diffuse=(1, 1, 1), specular=(1, 1, 1))],
        objects=[obj],
    )
    frame = raycaster.render(scene)
    assert_finite(frame.color, frame.normal, frame.diffuse, frame.specular)
    assert (frame.alpha > 0).sum() > 100


# --- Large coordinates ------------------------------------------------------------------------


@pytest.mark.parametrize("offset", [1e5, 1e7])
def test_large_offsets_render_the_same_image(offset):
    base = raycaster.load_scene(SCENES / "primitives.toml")
    moved = translated(base, offset * np.array([1.0, -0.6, 0.3]))
    near = raycaster.render(base, 160, 120)
    far = raycaster.render(moved, 160, 120)
    diff = compare_arrays(near.color, far.color)
    assert diff.passed, diff.summary()
    acc, _ = accuracy(moved, 160, 120)
    assert_targets(acc, f"offset {offset:g}")


def test_without_recentring_1e7_is_visibly_wrong():
    # The knob exists to show what recentring buys: float32 world coordinates at 1e7
    # keep about one unit of precision, so the unit-sized objects fall apart.
    base = raycaster.load_scene(SCENES / "primitives.toml")
    moved = translated(base, 1e7 * np.array([1.0, -0.6, 0.3]))
    near = raycaster.render(base, 160, 120)
    far = raycaster.render(moved, 160, 120, prepared=raycaster.prepare(moved, 160, 120, recenter=False))
    assert_finite(far.color)
    diff = compare_arrays(near.color, far.color)
    assert not diff.passed
    assert diff.fail_fraction_percent > 2.0, diff.summary()


# --- A camera inside an object, or on its surface ---------------------------------------------


def test_camera_inside_a_sphere_sees_the_lit_inside():
    """Eye and light at the centre of a sphere of radius 2: every ray meets the wall at
    t = 2 head-on, with n (turned to the viewer) = s = v, so s.n = r.v = 1 and the colour
    is rho_a I_a + rho_d I_d + rho_s I_s everywhere; Z = 2 cos(angle off the view axis)."""
    light = Light("point", position=(0, 0, 0), ambient=(0.5, 0.5, 0.5), diffuse=(1, 1, 1), specular=(1, 1, 1))
    scene = Scene(
        image=ImageSettings(width=64, height=48),
        camera=Camera(eye=(0, 0, 0), look_at=(0, 0, -1), fov_deg=60),
        materials={"grey": GREY},
        lights=[light],
        objects=[SceneObject(Sphere(radius=2.0), material="grey")],
    )
    frame = raycaster.render(scene)
    assert_finite(frame.color)
    # 0.2 x 0.5 + 0.6 x 1 + 0.4 x 1
    np.testing.assert_allclose(frame.color, np.full(frame.color.shape, 1.1), rtol=1e-6)
    rows, cols = np.mgrid[0:48, 0:64]
    _, d = scene.camera.generate_rays(rows.ravel() + 0.5, cols.ravel() + 0.5, 64, 48)
    np.testing.assert_allclose(frame.depth, (2.0 * -d[:, 2]).reshape(48, 64), rtol=1e-5)


def test_camera_inside_a_box_sees_each_wall_lit_head_on():
    """Eye and light at the centre of a box: along ray d the wall hit is the axis k of the
    largest |d_k|, at t = h_k / |d_k|, and n = s = v -> s.n = |d_k|, r.v = 2 d_k^2 - 1."""
    light = Light("point", position=(0, 0, 0), ambient=(0.5, 0.5, 0.5), diffuse=(1, 1, 1), specular=(1, 1, 1))
    half = np.array([1.0, 1.5, 2.0])
    scene = Scene(
        image=ImageSettings(width=64, height=48),
        camera=Camera(eye=(0, 0, 0), look_at=(1, 0.5, -1), fov_deg=90),
        materials={"grey": GREY},
        lights=[light],
        objects=[SceneObject(Box(size=2 * half), material="grey")],
    )
    frame = raycaster.render(scene)
    assert_finite(frame.color)
    rows, cols = np.mgrid[0:48, 0:64]
    _, d = scene.camera.generate_rays(rows.ravel() + 0.5, cols.ravel() + 0.5, 64, 48)
    t_walls = half / np.abs(d)
    k = np.argmin(t_walls, axis=1)
    cos = np.abs(d[np.arange(len(d)), k])
    expected = 0.2 * 0.5 + 0.6 * cos + 0.4 * np.maximum(2 * cos**2 - 1, 0) ** 20
    # Pixels whose ray runs within a hair of a box edge could see either wall: skip them.
    t_sorted = np.sort(t_walls, axis=1)
    clear = (t_sorted[:, 1] - t_sorted[:, 0]) > 1e-4
    np.testing.assert_allclose(frame.color[..., 0].ravel()[clear], expected[clear], rtol=1e-5)


def test_camera_on_a_surface_sees_it_at_depth_zero():
    """Documented behaviour (docs/accuracy.md): Embree counts t = 0 as a hit, so an eye
    exactly on a plane sees that plane at Z = 0 in every pixel, shaded at the eye point
    with the normal turned to each ray; rays going up see its underside, lit by ambient
    only. (The analytic reference counts t > 0 only and sees nothing there.)"""
    light = Light("point", position=(0, 3, 0), ambient=(0.3, 0.3, 0.3), diffuse=(1, 1, 1), specular=(1, 1, 1))
    eye = np.array([0.0, 0.0, 3.0])
    scene = _plane_scene(light, eye=eye, look_at=(0, -1, -2), size=(64, 48))
    frame = raycaster.render(scene)
    assert_finite(frame.color)
    assert np.all(frame.depth == 0.0) and np.all(frame.alpha == 1.0)
    rows, cols = np.mgrid[0:48, 0:64]
    _, d = scene.camera.generate_rays(rows.ravel() + 0.5, cols.ravel() + 0.5, 64, 48)
    down = d[:, 1] < 0
    n = np.where(down[:, None], [0.0, 1.0, 0.0], [0.0, -1.0, 0.0])
    expected = np.empty((len(d), 3))
    for i in range(len(d)):  # at the eye point, v = -d per ray
        expected[i] = _expected_phong(eye[None], n[i : i + 1], eye - d[i], light.position, GREY, light)[0]
    np.testing.assert_allclose(frame.color.reshape(-1, 3), expected, rtol=1e-5, atol=1e-7)
    ref_hits = intersect(scene, np.tile(eye, (len(d), 1)), d)
    assert np.all(ref_hits.obj == -1)


# --- Determinism ------------------------------------------------------------------------------


@pytest.mark.parametrize("samples", [1, 4])
def test_bit_identical_across_threads_and_runs(samples, many_bands):
    scene = raycaster.load_scene(SCENES / "primitives.toml")
    prep = raycaster.prepare(scene, 160, 120)
    frames = [raycaster.render(scene, 160, 120, samples, threads=t, prepared=prep) for t in (1, 2, 2, 1)]
    frames.append(raycaster.render(scene, 160, 120, samples, threads=2))  # a fresh BVH too
    assert [f.metadata["raycaster:threads"] for f in frames] == [1, 2, 2, 1, 2]
    for other in frames[1:]:
        assert_same_frame(other, frames[0])
