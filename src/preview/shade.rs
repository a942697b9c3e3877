//! A shaded view of a level set's zero surface: sphere tracing through the
//! grid's trilinearly interpolated values, with a key light, a light at
//! the camera and a small highlight, seen by an orthographic camera from a
//! fixed direction that frames the grid's active voxels.
//!
//! A level set's values are distances within its band and ±W·h beyond it,
//! never more than the true distance to the surface, so a step by the
//! value (0.8 of it, at least a quarter voxel) does not pass the surface
//! by more than that quarter voxel; where the sign turns negative the hit
//! is found by bisection.

use std::path::Path;

use rayon::prelude::*;

use super::{float_grid, grid_names, Accessor, Bounds, Image, PreviewError};
use crate::tree::Tree;
use crate::vdb::{GridClass, Transform, VdbFile};

/// Outside the surface.
pub const BACKGROUND: [u8; 3] = [255, 255, 255];
/// Surface colour of the zone (`mz`).
pub const ZONE_COLOUR: [u8; 3] = [90, 150, 205];
/// Surface colour of any other level set.
pub const SURFACE_COLOUR: [u8; 3] = [200, 200, 200];

/// The camera: a direction from the framed box's centre and a picture side.
#[derive(Clone, Copy, PartialEq, Debug)]
pub struct Camera {
    /// Angle of the camera around z, from +x towards +y, degrees.
    pub azimuth: f64,
    /// Angle of the camera above the xy plane, degrees (−90 to 90).
    pub elevation: f64,
    /// Width and height of the picture, pixels.
    pub size: u32,
}

impl Camera {
    /// The default view: from +x, −y and above (azimuth −60°, elevation 30°),
    /// 384 pixels square.
    pub const DEFAULT: Camera = Camera { azimuth: -60.0, elevation: 30.0, size: 384 };

    /// Checks the ranges.
    ///
    /// # Errors
    /// [`PreviewError::Invalid`] naming the option.
    pub fn check(&self) -> Result<(), PreviewError> {
        if !self.azimuth.is_finite() {
            return Err(PreviewError::Invalid("--azimuth must be a number of degrees".into()));
        }
        if !(self.elevation >= -90.0 && self.elevation <= 90.0) {
            return Err(PreviewError::Invalid(format!("--elevation must lie in [-90, 90] degrees, got {}", self.elevation)));
        }
        if !(16..=4096).contains(&self.size) {
            return Err(PreviewError::Invalid(format!("--size must lie in 16..=4096 pixels, got {}", self.size)));
        }
        Ok(())
    }
}

/// The level set `name` of `file` and its grid box, for [`render`].
///
/// # Errors
/// [`PreviewError::NoGrid`], [`PreviewError::NotFloat`],
/// [`PreviewError::Invalid`] for a grid that is not a level set,
/// [`PreviewError::Empty`].
pub fn level_set<'a>(file: &'a VdbFile, path: &Path, name: &str) -> Result<(&'a Tree, &'a Transform, Bounds), PreviewError> {
    let p = || path.display().to_string();
    let Some((g, t)) = float_grid(file, path, name)? else {
        return Err(PreviewError::NoGrid { path: p(), wanted: name.into(), available: grid_names(file) });
    };
    if g.info.class != Some(GridClass::LevelSet) || !(t.background > 0.0) {
        return Err(PreviewError::Invalid(format!("{}: grid {name:?} is not a level set; a shaded view needs one (e.g. mz or df)", p())));
    }
    let (lo, hi) = t.active_bbox().ok_or_else(|| PreviewError::Empty { path: p() })?;
    Ok((t, &g.info.transform, Bounds { lo, hi }))
}

type V3 = [f64; 3];

fn add(a: V3, b: V3) -> V3 {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}
fn mul(a: V3, s: f64) -> V3 {
    [a[0] * s, a[1] * s, a[2] * s]
}
fn dot(a: V3, b: V3) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}
fn cross(a: V3, b: V3) -> V3 {
    [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
}
fn normalize(a: V3) -> V3 {
    let n = dot(a, a).sqrt();
    if n > 0.0 {
        mul(a, 1.0 / n)
    } else {
        a
    }
}

/// Trilinear samples of a tree in world coordinates.
struct Sampler<'a> {
    acc: Accessor<'a>,
    scale: V3,
    translation: V3,
}

impl Sampler<'_> {
    fn at(&mut self, w: V3) -> f64 {
        let p: V3 = std::array::from_fn(|a| (w[a] - self.translation[a]) / self.scale[a]);
        let f = p.map(f64::floor);
        let t: V3 = std::array::from_fn(|a| p[a] - f[a]);
        let base = f.map(|x| x as i32);
        let mut v = 0.0;
        for corner in 0..8 {
            let d = [corner >> 2 & 1, corner >> 1 & 1, corner & 1];
            let mut wgt = 1.0;
            for a in 0..3 {
                wgt *= if d[a] == 1 { t[a] } else { 1.0 - t[a] };
            }
            if wgt > 0.0 {
                v += wgt * self.acc.get([base[0] + d[0], base[1] + d[1], base[2] + d[2]]) as f64;
            }
        }
        v
    }
}

/// The shaded view of `tree` (a level set with `transform`), framing the
/// voxel box `frame_box`, in `colour`.
///
/// # Errors
/// [`PreviewError::Invalid`] for a camera out of range.
pub fn render(tree: &Tree, transform: &Transform, frame_box: Bounds, camera: &Camera, colour: [u8; 3]) -> Result<Image, PreviewError> {
    camera.check()?;
    let n = camera.size;
    let world = |c: [i32; 3], grow: f64| -> V3 { std::array::from_fn(|a| (c[a] as f64 + grow) * transform.scale[a] + transform.translation[a]) };
    // The box, one voxel wider than the active voxels (with a negative
    // scale its corners swap).
    let (c0, c1) = (world(frame_box.lo, -1.0), world(frame_box.hi, 1.0));
    let lo: V3 = std::array::from_fn(|a| c0[a].min(c1[a]));
    let hi: V3 = std::array::from_fn(|a| c0[a].max(c1[a]));
    let centre = mul(add(lo, hi), 0.5);
    let radius = 0.5 * dot(add(hi, mul(lo, -1.0)), add(hi, mul(lo, -1.0))).sqrt();
    let (az, el) = (camera.azimuth.to_radians(), camera.elevation.to_radians());
    let to_camera = [el.cos() * az.cos(), el.cos() * az.sin(), el.sin()];
    let forward = mul(to_camera, -1.0);
    let up0 = if forward[2].abs() > 0.999 { [0.0, 1.0, 0.0] } else { [0.0, 0.0, 1.0] };
    let right = normalize(cross(forward, up0));
    let up = cross(right, forward);
    let key = normalize(add(add(to_camera, mul(right, -0.6)), mul(up, 0.8)));
    // Frame the box's corners as the camera sees them.
    let half_view = 1.05
        * (0..8)
            .map(|i| {
                let corner = [if i & 4 == 0 { lo[0] } else { hi[0] }, if i & 2 == 0 { lo[1] } else { hi[1] }, if i & 1 == 0 { lo[2] } else { hi[2] }];
                let d = add(corner, mul(centre, -1.0));
                dot(d, right).abs().max(dot(d, up).abs())
            })
            .fold(0.0, f64::max);
    let voxel = transform.scale.iter().fold(f64::INFINITY, |m, s| m.min(s.abs()));
    let min_step = 0.25 * voxel;
    let rows: Vec<Vec<u8>> = (0..n)
        .into_par_iter()
        .map(|y| {
            let mut s = Sampler { acc: Accessor::new(tree), scale: transform.scale, translation: transform.translation };
            let mut row = Vec::with_capacity(3 * n as usize);
            for x in 0..n {
                let u = ((x as f64 + 0.5) / n as f64 * 2.0 - 1.0) * half_view;
                let v = (1.0 - (y as f64 + 0.5) / n as f64 * 2.0) * half_view;
                let origin = add(add(add(centre, mul(to_camera, 2.0 * radius)), mul(right, u)), mul(up, v));
                let c = trace(&mut s, origin, forward, lo, hi, min_step).map(|p| shade(&mut s, p, voxel, to_camera, key, colour)).unwrap_or(BACKGROUND);
                row.extend_from_slice(&c);
            }
            row
        })
        .collect();
    Ok(Image { width: n, height: n, rgb: rows.concat() })
}

/// The first point where the ray `origin + t·dir` meets the zero surface
/// inside the box `[lo, hi]`.
fn trace(s: &mut Sampler<'_>, origin: V3, dir: V3, lo: V3, hi: V3, min_step: f64) -> Option<V3> {
    let (mut t0, mut t1) = (0.0f64, f64::INFINITY);
    for a in 0..3 {
        if dir[a].abs() < 1e-12 {
            if origin[a] < lo[a] || origin[a] > hi[a] {
                return None;
            }
            continue;
        }
        let (p, q) = ((lo[a] - origin[a]) / dir[a], (hi[a] - origin[a]) / dir[a]);
        t0 = t0.max(p.min(q));
        t1 = t1.min(p.max(q));
    }
    if t0 > t1 {
        return None;
    }
    let at = |t: f64| add(origin, mul(dir, t));
    let mut t = t0;
    let mut phi = s.at(at(t));
    if phi <= 0.0 {
        return Some(at(t));
    }
    while t < t1 {
        let next = t + (0.8 * phi).max(min_step);
        let p = s.at(at(next));
        if p <= 0.0 {
            let (mut a, mut b) = (t, next);
            for _ in 0..12 {
                let m = 0.5 * (a + b);
                if s.at(at(m)) > 0.0 {
                    a = m;
                } else {
                    b = m;
                }
            }
            return Some(at(0.5 * (a + b)));
        }
        t = next;
        phi = p;
    }
    None
}

/// The colour of the surface point `p`: ambient, the key light, a light at
/// the camera and a highlight of the key light.
fn shade(s: &mut Sampler<'_>, p: V3, voxel: f64, to_camera: V3, key: V3, colour: [u8; 3]) -> [u8; 3] {
    let d = 0.5 * voxel;
    let g: V3 = std::array::from_fn(|a| {
        let mut e = [0.0; 3];
        e[a] = d;
        s.at(add(p, e)) - s.at(add(p, mul(e, -1.0)))
    });
    // A flat spot (no gradient) faces the camera.
    let nrm = if dot(g, g) > 0.0 { normalize(g) } else { to_camera };
    let diffuse = dot(nrm, key).max(0.0);
    let head = dot(nrm, to_camera).max(0.0);
    let spec = dot(nrm, normalize(add(key, to_camera))).max(0.0).powi(40);
    let light = 0.12 + 0.5 * diffuse + 0.38 * head;
    colour.map(|c| (c as f64 * light + 255.0 * 0.3 * spec).round().clamp(0.0, 255.0) as u8)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A level set of a ball of radius `r` voxels about the origin, band
    /// half-width 3 voxels, voxel size `h`.
    fn ball(r: f64, h: f64) -> Tree {
        let bg = (3.0 * h) as f32;
        let mut t = Tree::new(bg);
        let n = r.ceil() as i32 + 4;
        for i in -n..=n {
            for j in -n..=n {
                for k in -n..=n {
                    let d = ((i * i + j * j + k * k) as f64).sqrt() - r;
                    let v = (d * h) as f32;
                    t.set_voxel([i, j, k], v.clamp(-bg, bg), v.abs() < bg);
                }
            }
        }
        t
    }

    #[test]
    fn a_ball_is_bright_in_the_middle_and_the_corners_are_background() {
        let h = 0.1;
        let t = ball(10.0, h);
        let (lo, hi) = t.active_bbox().unwrap();
        let cam = Camera { size: 64, ..Camera::DEFAULT };
        let img = render(&t, &Transform::uniform(h), Bounds { lo, hi }, &cam, SURFACE_COLOUR).unwrap();
        let lum = |c: [u8; 3]| c.iter().map(|&x| x as u32).sum::<u32>();
        for (x, y) in [(0, 0), (63, 0), (0, 63), (63, 63)] {
            assert_eq!(img.pixel(x, y), BACKGROUND);
        }
        let centre = img.pixel(32, 32);
        assert_ne!(centre, BACKGROUND);
        // Facing the camera, the middle is lit by both lights; the ball's
        // rim (2 pixels inside its silhouette, about 11 pixels from the
        // middle at this framing) turns away from them.
        assert!(lum(centre) > 3 * 150, "centre {centre:?}");
        let rim = (0..32).map(|x| img.pixel(x, 32)).find(|&c| c != BACKGROUND).unwrap();
        assert!(lum(rim) < lum(centre), "rim {rim:?}, centre {centre:?}");
        // The silhouette is the ball's: radius 10 voxels = 1.0 world units,
        // in a picture 1.05 times as wide as the box seen from the camera
        // (at most its diagonal, at least its side).
        let side = (hi[0] - lo[0] + 2) as f64 * h;
        let covered = img.rgb.chunks(3).filter(|c| c != &BACKGROUND).count() as f64;
        let share = |half_view: f64| std::f64::consts::PI * (64.0 / (2.0 * 1.05 * half_view)).powi(2);
        let (least, most) = (share(0.5 * side * 3f64.sqrt()), share(0.5 * side));
        assert!(covered > 0.9 * least && covered < 1.1 * most, "{covered} pixels, expected {least} .. {most}");
        // Deterministic.
        assert_eq!(img, render(&t, &Transform::uniform(h), Bounds { lo, hi }, &cam, SURFACE_COLOUR).unwrap());
    }
}
