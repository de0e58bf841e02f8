//! Procedural scene layouts, built in a z-up "scene" frame and moved to a generic world frame.

use crate::mesh::{MeshBuilder, ObjectKind, SceneMesh, sagging_curve};
use crate::texture::{Material, Pattern};
use crate::{Preset, SynthError};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use retrofit_core::nalgebra::{UnitQuaternion, Vector3};
use retrofit_core::{Rigid3, Vec3};

/// The look-at centre of the cameras and scanners, in the scene frame.
pub(crate) const TARGET_IN_SCENE: [f64; 3] = [0.0, 0.6, 0.7];

/// A built scene: its mesh in world coordinates and the frame it was laid out in.
#[derive(Debug)]
pub(crate) struct Layout {
    pub mesh: SceneMesh,
    pub world_from_scene: Rigid3,
}

/// A generic rigid motion, so that no plane of the scene lies on a 1 cm voxel face of the world
/// frame (the ETH3D evaluator voxelises in world coordinates).
pub(crate) fn world_from_scene(seed: u64) -> Rigid3 {
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x5CE4_E000_0000_0001);
    let axis = Vector3::new(
        0.31 + rng.random_range(-0.05..0.05),
        -0.22 + rng.random_range(-0.05..0.05),
        0.92,
    );
    let angle = 0.37 + rng.random_range(-0.05..0.05);
    let rot = UnitQuaternion::from_scaled_axis(axis.normalize() * angle);
    let t = Vec3::new(
        0.1237 + rng.random_range(-0.01..0.01),
        -0.2913 + rng.random_range(-0.01..0.01),
        0.0529 + rng.random_range(-0.01..0.01),
    );
    Rigid3::new(rot, t)
}

struct Palette {
    rng: ChaCha8Rng,
    next_seed: u32,
}

impl Palette {
    fn material(
        &mut self,
        dark: [f32; 3],
        light: [f32; 3],
        pattern: Pattern,
        max_wavelength: f64,
    ) -> Material {
        // jitter the colours a little per seed
        let j = self.rng.random_range(-0.04f32..0.04);
        let jit = |c: [f32; 3]| {
            [
                (c[0] + j).clamp(0.0, 1.0),
                (c[1] - j).clamp(0.0, 1.0),
                (c[2] + 0.5 * j).clamp(0.0, 1.0),
            ]
        };
        self.next_seed = self.next_seed.wrapping_add(0x9E37_79B9);
        Material {
            dark: jit(dark),
            light: jit(light),
            pattern,
            max_wavelength,
            seed: self.next_seed,
        }
    }
}

fn j(rng: &mut ChaCha8Rng, a: f64) -> f64 {
    rng.random_range(-a..=a)
}

fn v(x: f64, y: f64, z: f64) -> Vec3 {
    Vec3::new(x, y, z)
}

/// Build the preset's mesh.
pub(crate) fn build(preset: Preset, seed: u64) -> Result<Layout, SynthError> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x0B1E_C750_0000_0002);
    let mut pal = Palette {
        rng: ChaCha8Rng::seed_from_u64(seed ^ 0xC010_0000_0000_0003),
        next_seed: (seed as u32) ^ ((seed >> 32) as u32) ^ 0x1234_5678,
    };
    let mut b = MeshBuilder::default();

    // every preset: a large ground plane
    let ground = pal.material([0.25, 0.22, 0.18], [0.85, 0.8, 0.7], Pattern::Noise, 0.8);
    b.plane(
        ObjectKind::Ground,
        "ground",
        v(0.0, 0.5, 0.0),
        v(5.0, 0.0, 0.0),
        v(0.0, 5.5, 0.0),
        ground,
    );

    match preset {
        Preset::ThinStructures => {
            walls(&mut b, &mut pal, &mut rng, true);
            let specs = [
                BoxSpec {
                    centre: v(-1.0 + j(&mut rng, 0.1), 1.1, 0.3),
                    half: v(0.35, 0.3, 0.3),
                    yaw: 0.35 + j(&mut rng, 0.1),
                    colours: ([0.15, 0.25, 0.45], [0.75, 0.85, 0.95]),
                    pattern: Pattern::Checker { cell: 0.08 },
                },
                BoxSpec {
                    centre: v(1.0 + j(&mut rng, 0.1), 1.5, 0.45),
                    half: v(0.3, 0.4, 0.45),
                    yaw: -0.25 + j(&mut rng, 0.1),
                    colours: ([0.45, 0.2, 0.12], [0.95, 0.75, 0.55]),
                    pattern: Pattern::Noise,
                },
            ];
            boxes(&mut b, &mut pal, &specs);
            let m = pal.material([0.2, 0.35, 0.15], [0.8, 0.95, 0.6], stripes(0.05, 2), 0.25);
            b.sphere("sphere", v(0.05 + j(&mut rng, 0.05), 1.2, 0.35), 0.35, m);

            // three poles of 12–20 mm
            let pole_xy = [(-0.55, 0.35), (0.45, 0.55), (1.45, 0.3)];
            let mut tops = Vec::new();
            for (k, (x, y)) in pole_xy.iter().enumerate() {
                let d = [0.012, 0.015, 0.018][k] + j(&mut rng, 0.0015);
                let h = 1.55 + 0.15 * k as f64 + j(&mut rng, 0.05);
                let base = v(x + j(&mut rng, 0.05), y + j(&mut rng, 0.05), 0.0);
                let top = base + v(j(&mut rng, 0.02), j(&mut rng, 0.02), h);
                let m = pal.material([0.05, 0.05, 0.08], [0.55, 0.5, 0.45], stripes(0.04, 2), 0.1);
                b.tube(
                    ObjectKind::Pole,
                    &format!("pole{}", k + 1),
                    &[base, top],
                    d,
                    m,
                );
                tops.push(top);
            }
            // cables of 5–8 mm between the pole tops and to the back wall
            let ends = [
                (
                    tops[0] - v(0.0, 0.0, 0.03),
                    tops[1] - v(0.0, 0.0, 0.03),
                    0.006,
                ),
                (
                    tops[1] - v(0.0, 0.0, 0.05),
                    tops[2] - v(0.0, 0.0, 0.05),
                    0.008,
                ),
                (tops[0] - v(0.0, 0.0, 0.15), v(-0.3, 2.2, 1.9), 0.005),
            ];
            for (k, (a, c, d)) in ends.iter().enumerate() {
                let sag = 0.12 + j(&mut rng, 0.04);
                let m = pal.material([0.02, 0.02, 0.02], [0.35, 0.3, 0.25], Pattern::Noise, 0.05);
                b.tube(
                    ObjectKind::Cable,
                    &format!("cable{}", k + 1),
                    &sagging_curve(*a, *c, sag, 48),
                    *d + j(&mut rng, 0.0005),
                    m,
                );
            }
            // a railing in front: three 20 mm posts, a 16 mm top rail and a 10 mm mid rail
            let (x0, x1, y) = (
                -2.0 + j(&mut rng, 0.05),
                -0.9 + j(&mut rng, 0.05),
                -0.1 + j(&mut rng, 0.05),
            );
            let mrail = pal.material([0.5, 0.1, 0.05], [0.95, 0.9, 0.85], stripes(0.06, 0), 0.1);
            for k in 0..3 {
                let x = x0 + (x1 - x0) * k as f64 / 2.0;
                b.tube(
                    ObjectKind::Rail,
                    &format!("rail_post{}", k + 1),
                    &[v(x, y, 0.0), v(x, y, 0.92)],
                    0.02,
                    mrail,
                );
            }
            b.tube(
                ObjectKind::Rail,
                "rail_top",
                &[v(x0 - 0.05, y, 0.92), v(x1 + 0.05, y, 0.92)],
                0.016,
                mrail,
            );
            b.tube(
                ObjectKind::Rail,
                "rail_mid",
                &[v(x0, y, 0.46), v(x1, y, 0.46)],
                0.010,
                mrail,
            );
        }
        Preset::Boxes => {
            walls(&mut b, &mut pal, &mut rng, true);
            let specs = [
                (
                    v(-1.1, 1.0, 0.3),
                    v(0.35, 0.3, 0.3),
                    [0.15, 0.25, 0.45],
                    [0.75, 0.85, 0.95],
                ),
                (
                    v(0.9, 1.4, 0.45),
                    v(0.3, 0.4, 0.45),
                    [0.45, 0.2, 0.12],
                    [0.95, 0.75, 0.55],
                ),
                (
                    v(0.0, 0.5, 0.2),
                    v(0.25, 0.2, 0.2),
                    [0.2, 0.35, 0.15],
                    [0.8, 0.95, 0.6],
                ),
                (
                    v(-0.2, 1.8, 0.7),
                    v(0.5, 0.25, 0.7),
                    [0.35, 0.3, 0.1],
                    [0.95, 0.9, 0.6],
                ),
            ];
            let specs: Vec<BoxSpec> = specs
                .iter()
                .enumerate()
                .map(|(k, (c, h, dark, light))| BoxSpec {
                    centre: c + v(j(&mut rng, 0.08), j(&mut rng, 0.08), 0.0),
                    half: *h,
                    yaw: 0.6 * k as f64 - 0.4 + j(&mut rng, 0.1),
                    colours: (*dark, *light),
                    pattern: if k % 2 == 0 {
                        Pattern::Checker {
                            cell: 0.06 + 0.02 * k as f64,
                        }
                    } else {
                        Pattern::Noise
                    },
                })
                .collect();
            boxes(&mut b, &mut pal, &specs);
        }
        Preset::Planes => {
            walls(&mut b, &mut pal, &mut rng, false);
            let specs = [
                (v(-0.9, 1.0, 0.8), 0.5, 0.45),
                (v(0.3, 1.4, 0.9), -0.4, 0.6),
                (v(1.2, 0.7, 0.6), 0.9, 0.4),
            ];
            for (k, (c, yaw, half)) in specs.iter().enumerate() {
                let yaw = yaw + j(&mut rng, 0.1);
                let tilt = 0.2 * (k as f64 - 1.0) + j(&mut rng, 0.05);
                let u = v(yaw.cos(), yaw.sin(), 0.0) * *half;
                let w =
                    v(-yaw.sin() * tilt.sin(), yaw.cos() * tilt.sin(), tilt.cos()) * (half * 0.9);
                let m = pal.material(
                    [0.1 + 0.1 * k as f32, 0.2, 0.3],
                    [0.9, 0.85, 0.6 + 0.1 * k as f32],
                    Pattern::Noise,
                    0.4,
                );
                b.plane(ObjectKind::Plane, &format!("plane{}", k + 1), *c, u, w, m);
            }
        }
    }
    let world_from_scene = world_from_scene(seed);
    let mesh = b.build(&world_from_scene)?;
    Ok(Layout {
        mesh,
        world_from_scene,
    })
}

/// A box of the scene: centre, half extents and yaw (radians) in the scene frame, and its
/// material's dark and light colours and pattern.
struct BoxSpec {
    centre: Vec3,
    half: Vec3,
    yaw: f64,
    colours: ([f32; 3], [f32; 3]),
    pattern: Pattern,
}

/// The boxes `box1`, `box2`, … of `specs`, in that order, their textures' wavelengths up to
/// 0.3 m.
fn boxes(b: &mut MeshBuilder, pal: &mut Palette, specs: &[BoxSpec]) {
    for (k, s) in specs.iter().enumerate() {
        let m = pal.material(s.colours.0, s.colours.1, s.pattern, 0.3);
        b.cuboid(
            ObjectKind::Box,
            &format!("box{}", k + 1),
            s.centre,
            s.half,
            s.yaw,
            m,
        );
    }
}

/// Bands of `period` metres along scene axis `axis`.
fn stripes(period: f64, axis: usize) -> Pattern {
    Pattern::Stripes { period, axis }
}

fn walls(b: &mut MeshBuilder, pal: &mut Palette, rng: &mut ChaCha8Rng, side: bool) {
    let back = (v(j(rng, 0.1), 2.6, 1.3), v(3.5, 0.05, 1.3));
    let checker = Pattern::Checker { cell: 0.2 };
    wall(
        b,
        pal,
        "back_wall",
        back,
        ([0.3, 0.28, 0.3], [0.95, 0.9, 0.85]),
        checker,
    );
    if side {
        let side = (v(2.6, 1.2, 1.1), v(0.05, 1.4, 1.1));
        wall(
            b,
            pal,
            "side_wall",
            side,
            ([0.35, 0.3, 0.2], [0.9, 0.95, 0.8]),
            Pattern::Noise,
        );
    }
}

/// A wall `name`: an axis-aligned box of (centre, half extents) in the scene frame, its
/// material of (dark, light) colours and `pattern` up to 0.6 m wavelength.
fn wall(
    b: &mut MeshBuilder,
    pal: &mut Palette,
    name: &str,
    (centre, half): (Vec3, Vec3),
    (dark, light): ([f32; 3], [f32; 3]),
    pattern: Pattern,
) {
    let m = pal.material(dark, light, pattern, 0.6);
    b.cuboid(ObjectKind::Wall, name, centre, half, 0.0, m);
}
