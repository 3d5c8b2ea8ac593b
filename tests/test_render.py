"""Offscreen renders checked against independent geometry: ray casting, back-projection, projection."""

from __future__ import annotations

import dataclasses
import time

import numpy as np
import pytest
import trimesh
from scipy.spatial import cKDTree

from mv6d.data.synth.environment import EnvironmentConfig, fractal_noise, sample_environment
from mv6d.data.synth.physics import BowlConfig, drop_objects, make_bowl_mesh
from mv6d.data.synth.render import SceneRenderer, add_depth_noise, panorama_background
from mv6d.data.synth.rigs import RIGS, sample_cameras, scene_rng
from mv6d.geometry.camera import MVYCB_INTRINSICS as K




@pytest.fixture(scope="module")
def scene(models, renderer):
    """FixCam scene 0: resting poses, cameras, environment and its renders (+ wall time per view)."""
    T_world_obj = drop_objects(models, scene_rng("fixcam", 0, "physics")).T_world_obj
    env = sample_environment(scene_rng("fixcam", 0, "environment"))
    T_world_cam = sample_cameras(RIGS["fixcam"], scene_rng("fixcam", 0, "cameras")).T_world_cam_true
    renderer.render(models, T_world_obj, T_world_cam[:1], env)  # warm-up: uploads the meshes
    start = time.perf_counter()
    views = renderer.render(models, T_world_obj, T_world_cam, env)
    per_view_s = (time.perf_counter() - start) / len(T_world_cam)
    return T_world_obj, T_world_cam, env, views, per_view_s


def _pixel_rays_cam(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """(N, 3) camera-frame directions through pixel centres (u, v), scaled to z = 1."""
    return np.stack([(u - K.cx) / K.fx, (v - K.cy) / K.fy, np.ones(len(u))], axis=1)


def _ray_cast(triangles: np.ndarray, origin: np.ndarray, dirs: np.ndarray) -> np.ndarray:
    """Nearest hit parameter t (N,) of rays origin + t * dirs with (F, 3, 3) triangles; inf if none.

    Moller-Trumbore, brute force over all triangles (both faces count).
    """
    a, b, c = triangles[:, 0], triangles[:, 1], triangles[:, 2]
    e1, e2 = b - a, c - a
    out = np.full(len(dirs), np.inf)
    for start in range(0, len(dirs), 64):
        d = dirs[start : start + 64, None, :]  # (n, 1, 3)
        p = np.cross(d, e2[None])  # (n, F, 3)
        det = np.einsum("nfk,fk->nf", p, e1)
        ok = np.abs(det) > 1e-14
        inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
        s = origin[None, :] - a  # (F, 3)
        uu = np.einsum("nfk,fk->nf", p, s) * inv
        q = np.cross(s, e1)  # (F, 3)
        vv = np.einsum("nk,fk->nf", d[:, 0], q) * inv
        t = np.einsum("fk,fk->f", e2, q)[None] * inv
        hit = ok & (uu >= 0) & (vv >= 0) & (uu + vv <= 1) & (t > 1e-9)
        out[start : start + 64] = np.where(hit, t, np.inf).min(axis=1)
    return out


def _rays_in_frame(T_world_frame: np.ndarray, T_world_cam: np.ndarray, u: np.ndarray, v: np.ndarray):
    """Origin (3,) and directions (N, 3) of the pixel rays in another frame (t stays z-depth)."""
    T = np.linalg.inv(T_world_frame) @ T_world_cam
    return T[:3, 3], _pixel_rays_cam(u, v) @ T[:3, :3].T


def _grow(mask: np.ndarray) -> np.ndarray:
    """(H, W) bool mask grown by one pixel (4-neighbourhood)."""
    out = mask.copy()
    out[1:] |= mask[:-1]
    out[:-1] |= mask[1:]
    out[:, 1:] |= mask[:, :-1]
    out[:, :-1] |= mask[:, 1:]
    return out


def _id_map(masks_visib: np.ndarray) -> np.ndarray:
    """(H, W) object index of each pixel, -1 where none."""
    ids = np.full(masks_visib.shape[1:], -1)
    for k, m in enumerate(masks_visib):
        ids[m] = k
    return ids


def test_outputs_and_timing(models, scene):
    _, T_world_cam, _, views, per_view_s = scene
    V, Kn = len(T_world_cam), len(models)
    assert views.rgb.shape == (V, K.height, K.width, 3) and views.rgb.dtype == np.uint8
    assert views.depth_m.shape == (V, K.height, K.width) and views.depth_m.dtype == np.float32
    assert views.masks_visib.shape == views.masks_full.shape == (V, Kn, K.height, K.width)
    print(f"render: {per_view_s:.3f} s per view (RGB + depth + visible and full masks)")
    assert per_view_s < 5.0


def test_depth_back_projects_onto_the_model_surface(models, scene):
    T_world_obj, T_world_cam, _, views, _ = scene
    checked = 0
    for k, model in enumerate(models):
        surface = cKDTree(trimesh.sample.sample_surface(model.mesh, 100_000, seed=k)[0])
        for v in range(len(T_world_cam)):
            rows, cols = np.nonzero(views.masks_visib[v, k])
            if len(rows) < 200:
                continue
            z = views.depth_m[v, rows, cols].astype(np.float64)
            p_cam = _pixel_rays_cam(cols.astype(float), rows.astype(float)) * z[:, None]
            T = np.linalg.inv(T_world_obj[k]) @ T_world_cam[v]
            p_obj = p_cam @ T[:3, :3].T + T[:3, 3]
            dist, _ = surface.query(p_obj)
            assert np.median(dist) < 2e-3, (model.name, v, np.median(dist))
            assert np.percentile(dist, 95) < 3e-3, (model.name, v)
            checked += 1
    assert checked >= 15


def test_depth_equals_the_ray_cast_distance(models, scene):
    T_world_obj, T_world_cam, _, views, _ = scene
    rng = np.random.default_rng(0)
    errors = []
    for k in (0, 1, 4, 9, 10):  # cans, box, bottle, banana, drill
        rows, cols = np.nonzero(views.masks_visib[0, k])
        if len(rows) == 0:
            continue
        pick = rng.choice(len(rows), size=min(40, len(rows)), replace=False)
        u, v = cols[pick].astype(float), rows[pick].astype(float)
        origin, dirs = _rays_in_frame(T_world_obj[k], T_world_cam[0], u, v)
        t = _ray_cast(np.asarray(models[k].mesh.triangles), origin, dirs)
        assert np.all(np.isfinite(t)), "every visible pixel's ray hits its object"
        errors.append(np.abs(t - views.depth_m[0, rows[pick], cols[pick]]))
    errors = np.concatenate(errors)
    assert len(errors) >= 100
    # Pixel-centre exact: a half-pixel offset would leave errors of ~0.5 mm on slanted faces.
    assert np.median(errors) < 5e-5 and np.percentile(errors, 99) < 5e-4, np.percentile(errors, [50, 99])


def test_visible_ids_and_depth_match_a_scene_ray_cast(models, scene):
    T_world_obj, T_world_cam, _, views, _ = scene
    bowl = make_bowl_mesh(BowlConfig(), visual=True)
    rng = np.random.default_rng(1)
    v = 1
    u_px = rng.integers(0, K.width, 400)
    v_px = rng.integers(0, K.height, 400)
    u, vv = u_px.astype(float), v_px.astype(float)
    # Nearest hit over all objects (ids 0..K-1) and the bowl (id K); none: -2.
    best_t = np.full(len(u), np.inf)
    best_id = np.full(len(u), -2)
    for k, model in enumerate(models):
        origin, dirs = _rays_in_frame(T_world_obj[k], T_world_cam[v], u, vv)
        radius = np.linalg.norm(np.asarray(model.mesh.vertices), axis=1).max()
        # Only rays passing the object's bounding sphere can hit it.
        along = -(dirs @ origin) / np.einsum("ij,ij->i", dirs, dirs)
        near = np.linalg.norm(origin + along[:, None] * dirs, axis=1) < radius
        t = np.full(len(u), np.inf)
        t[near] = _ray_cast(np.asarray(model.mesh.triangles), origin, dirs[near])
        closer = t < best_t
        best_t[closer], best_id[closer] = t[closer], k
    origin, dirs = _rays_in_frame(np.eye(4), T_world_cam[v], u, vv)
    t = _ray_cast(np.asarray(bowl.triangles), origin, dirs)
    closer = t < best_t
    best_t[closer], best_id[closer] = t[closer], len(models)

    rendered = _id_map(views.masks_visib[v])[v_px, u_px]
    depth = views.depth_m[v, v_px, u_px]
    rendered = np.where((rendered < 0) & (depth > 0), len(models), rendered)  # bowl
    rendered = np.where(depth == 0, -2, rendered)
    agree = rendered == best_id
    assert agree.mean() > 0.98, (rendered[~agree], best_id[~agree])
    assert (best_id >= 0).sum() > 100 and (best_id < len(models)).sum() > 50  # the sample sees things
    hit = agree & (best_id >= 0)
    assert np.abs(best_t[hit] - depth[hit]).max() < 1e-3


def test_masks_are_disjoint_and_consistent_with_depth(models, scene):
    T_world_obj, T_world_cam, _, views, _ = scene
    visib, full, depth = views.masks_visib, views.masks_full, views.depth_m
    assert visib.sum(axis=1).max() <= 1  # disjoint
    assert not (visib & ~full).any()  # visible is part of the unoccluded silhouette
    assert np.all(depth[visib.any(axis=1)] > 0)
    occluded = full & ~visib
    assert occluded.sum() > 1000  # heavy clutter: a lot is hidden
    # Hidden pixels have something in front: the object's own surface there is farther away.
    rng = np.random.default_rng(2)
    v, k = np.unravel_index(np.argmax(occluded.sum(axis=(2, 3))), occluded.shape[:2])
    rows, cols = np.nonzero(occluded[v, k])
    pick = rng.choice(len(rows), size=min(60, len(rows)), replace=False)
    origin, dirs = _rays_in_frame(T_world_obj[k], T_world_cam[v], cols[pick].astype(float), rows[pick].astype(float))
    own = _ray_cast(np.asarray(models[k].mesh.triangles), origin, dirs)
    assert np.mean(own > depth[v, rows[pick], cols[pick]] + 1e-4) > 0.97


def test_full_masks_match_the_projected_model(models, scene):
    T_world_obj, T_world_cam, _, views, _ = scene
    for k in (1, 5, 10):
        pts = trimesh.sample.sample_surface(models[k].mesh, 50_000, seed=k)[0]
        for v in range(len(T_world_cam)):
            T = np.linalg.inv(T_world_cam[v]) @ T_world_obj[k]
            p = pts @ T[:3, :3].T + T[:3, 3]
            u = np.rint(K.fx * p[:, 0] / p[:, 2] + K.cx).astype(int)
            w = np.rint(K.fy * p[:, 1] / p[:, 2] + K.cy).astype(int)
            inside = (u >= 0) & (u < K.width) & (w >= 0) & (w < K.height)
            mask = views.masks_full[v, k]
            hits = np.zeros_like(mask)
            hits[w[inside], u[inside]] = True
            # Projected surface points fall in the mask (up to edge pixels) ...
            assert _grow(mask)[w[inside], u[inside]].mean() > 0.999
            # ... and cover it (every mask pixel has a projected point within one pixel).
            assert _grow(hits)[mask].mean() > 0.995, (models[k].name, v, _grow(hits)[mask].mean())


def test_background_is_the_panorama_in_the_ray_direction(scene):
    _, T_world_cam, env, views, _ = scene
    h = 256
    polar = (np.arange(h) + 0.5) / h * np.pi
    azimuth = (np.arange(2 * h) + 0.5) / (2 * h) * 2 * np.pi
    P, A = np.meshgrid(polar, azimuth, indexing="ij")
    coded = np.stack([127.5 + 127.5 * np.cos(A), 127.5 + 127.5 * np.sin(A), P / np.pi * 255], -1)
    back = panorama_background(np.rint(coded).astype(np.uint8), T_world_cam[2], K).astype(float)
    rows, cols = np.mgrid[0 : K.height : 7, 0 : K.width : 7]
    d = _pixel_rays_cam(cols.ravel().astype(float), rows.ravel().astype(float)) @ T_world_cam[2][:3, :3].T
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    az, po = np.arctan2(d[:, 1], d[:, 0]), np.arccos(d[:, 2])
    expected = np.stack([127.5 + 127.5 * np.cos(az), 127.5 + 127.5 * np.sin(az), po / np.pi * 255], -1)
    np.testing.assert_allclose(back[rows.ravel(), cols.ravel()], expected, atol=2.5)
    # In the scene render, pixels well away from any surface show exactly the panorama.
    v = 0
    empty = views.depth_m[v] == 0
    far = ~_grow(_grow(~empty))
    assert far.mean() > 0.2
    pano = panorama_background(env.panorama, T_world_cam[v], K)
    np.testing.assert_array_equal(views.rgb[v][far], pano[far])


def test_lights_light_the_objects(models, renderer, scene):
    T_world_obj, T_world_cam, env, views, _ = scene
    brighter = dataclasses.replace(env, lights=tuple(dataclasses.replace(l, intensity=2 * l.intensity) for l in env.lights))
    again = renderer.render(models, T_world_obj, T_world_cam[:1], brighter)
    objects = views.masks_visib[0].any(axis=0)
    base = views.rgb[0][objects].astype(float).mean()
    assert 40 < base < 230  # lit, not saturated
    assert again.rgb[0][objects].astype(float).mean() > base + 10
    np.testing.assert_array_equal(again.depth_m[0], views.depth_m[0])


def test_head_light_mode_and_no_bowl(models, renderer, scene):
    T_world_obj, T_world_cam, _, _, _ = scene
    out = renderer.render(models[:2], T_world_obj[:2], T_world_cam[:1], None, bowl=None)
    assert out.masks_visib.shape == (1, 2) + K.shape
    depth = out.depth_m[0]
    # Without the bowl, only the two objects have depth, exactly where their masks are.
    np.testing.assert_array_equal(depth > 0, out.masks_visib[0].any(axis=0))
    assert np.all(out.rgb[0][~_grow(depth > 0)] == 0)  # black background (edges are antialiased)


def test_add_depth_noise():
    rng = np.random.default_rng(0)
    depth = np.zeros((200, 300), np.float32)
    depth[50:150] = 0.8
    noisy = add_depth_noise(depth, 0.002, rng)
    assert noisy.dtype == np.float32
    np.testing.assert_array_equal(noisy[depth == 0], 0.0)
    diff = (noisy - depth)[depth > 0]
    assert diff.std() == pytest.approx(0.002, rel=0.05)
    assert abs(diff.mean()) < 0.0001
    np.testing.assert_array_equal(add_depth_noise(depth, 0.0, rng), depth)
    with pytest.raises(ValueError, match="sigma_m must be a finite number >= 0"):
        add_depth_noise(depth, -1.0, rng)


def test_render_errors(models, scene):
    T_world_obj, T_world_cam, _, _, _ = scene
    r = SceneRenderer()
    with pytest.raises(ValueError, match=r"T_world_obj must have shape \(11, 4, 4\)"):
        r.render(models, T_world_obj[:3], T_world_cam)
    with pytest.raises(ValueError, match=r"T_world_cam must have shape \(V, 4, 4\)"):
        r.render(models, T_world_obj, T_world_cam[0])
    with pytest.raises(ValueError, match="must not share a mesh object"):
        r.render([models[0], models[0]], T_world_obj[:2], T_world_cam)
    r.close()
    r.close()  # idempotent
    with pytest.raises(ValueError, match="was closed"):
        r.render(models, T_world_obj, T_world_cam)
    with pytest.raises(ValueError, match="need 0 < znear_m < zfar_m"):
        SceneRenderer(znear_m=1.0, zfar_m=0.5)
    with pytest.raises(ValueError, match="intrinsics must be an Intrinsics"):
        SceneRenderer(intrinsics=(500.0, 500.0, 320.0, 240.0))  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=r"panorama must have shape \(P, 2P, 3\)"):
        panorama_background(np.zeros((10, 10, 3), np.uint8), np.eye(4), K)


def test_environment_is_deterministic_and_varies():
    a = sample_environment(np.random.default_rng(5))
    b = sample_environment(np.random.default_rng(5))
    np.testing.assert_array_equal(a.panorama, b.panorama)
    np.testing.assert_array_equal(a.bowl_texture, b.bowl_texture)
    assert a.lights == b.lights
    envs = [sample_environment(scene_rng("fixcam", i, "environment")) for i in range(6)]
    means = np.array([e.panorama.reshape(-1, 3).mean(0) for e in envs])
    assert np.ptp(means, axis=0).max() > 30  # backgrounds differ in colour
    assert len({e.bowl_texture.tobytes() for e in envs}) == 6
    for e in envs:
        assert e.panorama.shape == (512, 1024, 3) and e.panorama.dtype == np.uint8
        assert e.panorama.std() > 5  # textured, not flat
        assert e.lights[0].kind == "directional" and all(l.kind == "point" for l in e.lights[1:])
        assert all(0 < c <= 1 for l in e.lights for c in l.color_rgb)
        assert e.lights[0].position_m[2] > 0  # the key light comes from above


def test_fractal_noise_range_and_wrap():
    n = fractal_noise(np.random.default_rng(0), (64, 128), 4, 4, wrap_x=True)
    assert n.shape == (64, 128) and n.min() == 0.0 and n.max() == pytest.approx(1.0)
    seam = np.abs(n[:, 0] - n[:, -1]).mean()
    neighbours = np.abs(np.diff(n, axis=1)).mean()
    assert seam < 3 * neighbours  # no visible seam where the panorama wraps around
    with pytest.raises(ValueError, match="fractal_noise needs positive"):
        fractal_noise(np.random.default_rng(0), (0, 10), 4, 4)
    with pytest.raises(ValueError, match="rng must be a numpy.random.Generator"):
        sample_environment(3)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=r"panorama_size must be \(2h, h\)"):
        EnvironmentConfig(panorama_size=(100, 100))


def test_msaa_only_changes_edges(models, renderer, scene):
    T_world_obj, T_world_cam, env, views, _ = scene
    fast = SceneRenderer(msaa=False)
    start = time.perf_counter()
    plain = fast.render(models, T_world_obj, T_world_cam[:1], env)
    print(f"render without MSAA: {time.perf_counter() - start:.3f} s per view")
    np.testing.assert_array_equal(plain.depth_m[0], views.depth_m[0])
    np.testing.assert_array_equal(plain.masks_visib[0], views.masks_visib[0])
    ids = _id_map(views.masks_visib[0]) + 2 * (views.depth_m[0] > 0)  # objects, bowl, background differ
    edges = np.zeros(ids.shape, bool)
    edges[:, 1:] |= ids[:, 1:] != ids[:, :-1]
    edges[1:] |= ids[1:] != ids[:-1]
    edges = _grow(_grow(edges))
    diff = np.abs(plain.rgb[0].astype(int) - views.rgb[0].astype(int)).max(axis=-1)
    assert np.mean(diff[~edges] <= 3) > 0.98
    assert diff[edges].mean() > 3 * diff[~edges].mean()
    # The renderer that made ``views`` still antialiases (the switch is per call).
    np.testing.assert_array_equal(renderer.render(models, T_world_obj, T_world_cam[:1], env).rgb[0], views.rgb[0])
    fast.close()


def test_renders_from_another_thread_after_the_main_one(models, renderer, scene):
    """EGL binds a context to one thread: a render releases it, so a GUI/worker thread can render next."""
    import concurrent.futures

    T_world_obj, T_world_cam, env, views, _ = scene
    renderer.render(models[:2], T_world_obj[:2], T_world_cam[:1], env)  # main thread first
    with concurrent.futures.ThreadPoolExecutor(max_workers=1) as pool:
        other = pool.submit(renderer.render, models, T_world_obj, T_world_cam[:1], env).result(timeout=60)
    np.testing.assert_array_equal(other.masks_visib[0], views.masks_visib[0])
    np.testing.assert_allclose(other.depth_m[0], views.depth_m[0], atol=1e-6)
