import pytest

from sphpetsc.scene import SceneError, builtin_cases, load_scene, parse_override


def test_builtin_cases_load_with_paper_data():
    assert {"static-cuboid", "neumann-cuboid"} <= set(builtin_cases())
    s = load_scene("static-cuboid")
    assert s.lattice_shape == (31, 31, 16)
    assert s.material.diffusivity == pytest.approx(1e-7)
    assert s.laser.power == 0.01 and s.laser.w0 == 1e-5 and s.laser.alpha == 2e5
    assert s.run.dt == 5e-7
    assert s.boundary.dirichlet == ("xmin", "xmax", "ymin", "ymax", "zmin")
    assert load_scene("neumann-cuboid").boundary.dirichlet == ()


@pytest.mark.parametrize("case,method,expected", [
    ("static-cuboid", "accurate", (1.5, "mirror", "fourth_order")), ("hemisphere", "accurate", (1.5, "corrected", "standard")),
    ("static-cuboid", "paper", (2.5, "none", "standard")), ("hemisphere", "paper", (2.5, "none", "standard"))])
def test_method_chooses_the_sph_defaults(case, method, expected):
    """sph.method picks h_ratio, surface treatment and Laplacian; explicit keys win over it."""
    s = load_scene(case, [f"sph.method='{method}'"])
    assert (s.sph.h_ratio, s.sph.surface_treatment, s.sph.laplacian)[:len(expected)] == expected
    own = load_scene(case, [f"sph.method='{method}'", "sph.h_ratio=2.0", "sph.surface_treatment='none'"])
    assert own.sph.h_ratio == 2.0 and own.sph.surface_treatment == "none"
    assert load_scene(case).sph.method == "accurate"


def test_outputs_clipped_to_the_run():
    """An output interval longer than the run gives one output, at its end (not an error)."""
    s = load_scene("static-cuboid", ["run.end_tau=0.05"])
    assert s.output_taus == (0.05,)
    assert load_scene("static-cuboid", ["run.end_tau=0.5", "run.output_every_tau=0.2"]).output_taus == (0.2, 0.4, 0.5)


@pytest.mark.parametrize("n,shape", [(31, (31, 31, 16)), (41, (41, 41, 21)), (51, (51, 51, 26))])
def test_paper_resolutions(n, shape):
    assert load_scene("static-cuboid", [f"particles.per_side={n}"]).lattice_shape == shape


def test_overrides_and_tau():
    s = load_scene("static-cuboid", ["sph.h_ratio=1.5", "run.end_tau=1", ("laser.nu", 7.5),
                                       "geometry.size=[4e-4, 1e-4, 5e-5]", "laser.x0=-1.5e-4"])
    assert s.sph.h_ratio == 1.5
    assert s.end_time == pytest.approx(2.5e-4)
    assert s.output_taus == (0.2, 0.4, 0.6, 0.8, 1.0)
    assert s.velocity == pytest.approx(7.5 * 4e-7 / 1e-5)
    assert s.lattice_shape == (124, 31, 16)          # dx from the shorter side
    assert parse_override("a.b=[1, 2]") == ("a.b", [1, 2])
    assert parse_override("a.b=word") == ("a.b", "word")


@pytest.mark.parametrize("override,needle", [
    ("sph.h_ratoi=2", "did you mean 'h_ratio'"),
    ("laser.power=-1", "laser.power"),
    ("particles.per_side=0", "particles.per_side"),
    ("boundary.dirichlet=['top']", "unknown face 'top'"),
    ("sph.kernel='cubic'", "sph.kernel"),
    ("run.dt='fast'", "run.dt"),
])
def test_errors_name_the_key(override, needle):
    with pytest.raises(SceneError, match=needle.replace("(", r"\(").replace("[", r"\[")):
        load_scene("static-cuboid", [override])


def test_scene_is_immutable():
    s = load_scene("static-cuboid")
    with pytest.raises(Exception):
        s.sph.h_ratio = 3.0
