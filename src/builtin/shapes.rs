//! The shapes: each builtin solid as an intersection of pieces.

use super::*;

/// Half length of the cutters (holes, notches, gaps, bores) along z: well
/// beyond every plate, so holes go through, and long enough that outside
/// the solid but inside a hole, near the plate, the (lower-bound) distance
/// is the exact distance to the hole's wall.
const CUT: f64 = 2.0;

fn centered(half: DVec3) -> Aabb {
    Aabb::new(-half, half)
}

fn zbox(center: DVec3, half: DVec3) -> Primitive {
    Primitive::Box { center, half }
}

fn zcyl(x: f64, y: f64, radius: f64, half_height: f64) -> Primitive {
    Primitive::Cylinder { center: DVec3::new(x, y, 0.0), axis: Axis::Z, radius, half_height }
}

/// Builds the named solid as an [`Intersection`].
pub(super) fn build(name: &str, params: &BuiltinParams) -> Result<Intersection, BuiltinError> {
    let name = name.strip_prefix("builtin:").unwrap_or(name);
    let Some(info) = CATALOG.iter().find(|i| i.name == name) else {
        let known = CATALOG.iter().map(|i| i.name).collect::<Vec<_>>().join(", ");
        return Err(BuiltinError::Unknown { name: name.to_string(), known });
    };
    let alpha = params.alpha;
    if !(alpha > 0.0 && alpha <= 1.0) {
        return Err(BuiltinError::BadParameter(format!("alpha must be in (0, 1], got {alpha}")));
    }
    let t = params.fin_thickness;
    if !(t.is_finite() && t > 0.0) {
        return Err(BuiltinError::BadParameter(format!("fin_thickness must be finite and > 0, got {t}")));
    }
    let (pieces, bounds) = match info.name {
        "box" => {
            let half = DVec3::new(1.5, 1.0, 0.5);
            (vec![Piece::solid(zbox(DVec3::ZERO, half))], centered(half))
        }
        "lblock" => {
            let half = DVec3::new(1.0, 1.0, 0.5);
            // The notch covers x ≥ 0, y ≥ 0 and overshoots the block.
            let notch = zbox(DVec3::new(0.75, 0.75, 0.0), DVec3::new(0.75, 0.75, CUT));
            (vec![Piece::solid(zbox(DVec3::ZERO, half)), Piece::hole(notch)], centered(half))
        }
        "cylinder" => (vec![Piece::solid(zcyl(0.0, 0.0, 0.5, 1.0))], centered(DVec3::new(0.5, 0.5, 1.0))),
        "torus" => {
            let prim = Primitive::Torus { center: DVec3::ZERO, major: 1.0, minor: 0.35 };
            (vec![Piece::solid(prim)], centered(DVec3::new(1.35, 1.35, 0.35)))
        }
        "hollow-sphere" => {
            let prim = Primitive::Shell { center: DVec3::ZERO, outer: 1.0, inner: 0.5 };
            (vec![Piece::solid(prim)], centered(DVec3::ONE))
        }
        "capsule" => {
            let prim = Primitive::Capsule { a: DVec3::new(0.0, 0.0, -0.7), b: DVec3::new(0.0, 0.0, 0.7), radius: 0.3 };
            (vec![Piece::solid(prim)], centered(DVec3::new(0.3, 0.3, 1.0)))
        }
        "gear" => gear(),
        "gasket" => {
            let mut pieces = vec![Piece::solid(zbox(DVec3::ZERO, DVec3::new(1.5, 1.0, 0.1)))];
            pieces.push(Piece::hole(zcyl(0.0, 0.0, 0.45, CUT)));
            for (x, y) in [(-1.1, -0.6), (1.1, -0.6), (-1.1, 0.6), (1.1, 0.6)] {
                pieces.push(Piece::hole(zcyl(x, y, 0.2, CUT)));
            }
            (pieces, centered(DVec3::new(1.5, 1.0, 0.1)))
        }
        "soccer-ball" => {
            let (planes, vertices) = truncated_icosahedron();
            (planes.into_iter().map(Piece::solid).collect(), Aabb::from_points(vertices))
        }
        "genus3" => {
            let half = DVec3::new(1.5, 0.6, 0.2);
            let mut pieces = vec![Piece::solid(zbox(DVec3::ZERO, half))];
            for x in [-1.0, 0.0, 1.0] {
                pieces.push(Piece::hole(zcyl(x, 0.0, 0.3, CUT)));
            }
            (pieces, centered(half))
        }
        "fin" => {
            if t >= 2.0 {
                return Err(BuiltinError::BadParameter(format!("fin_thickness must be < 2 (the block width), got {t}")));
            }
            // Block z ∈ [−0.6, 0], plate |x| ≤ t/2, z ∈ [0, 0.6]; the notches
            // x ∈ [−1.5, −t/2] and [t/2, 1.5], |y| ≤ 1, z ∈ [0, CUT] overshoot
            // the block in x, y and above.
            let half = DVec3::new(1.0, 0.6, 0.6);
            let h = 0.5 * t;
            let nx = 0.5 * (1.5 + h);
            let nhalf = DVec3::new(0.5 * (1.5 - h), 1.0, 0.5 * CUT);
            (
                vec![
                    Piece::solid(zbox(DVec3::ZERO, half)),
                    Piece::hole(zbox(DVec3::new(-nx, 0.0, 0.5 * CUT), nhalf)),
                    Piece::hole(zbox(DVec3::new(nx, 0.0, 0.5 * CUT), nhalf)),
                ],
                centered(half),
            )
        }
        _ => unreachable!("every catalog name is built"),
    };
    Ok(Intersection::new(info.name, pieces, bounds, alpha))
}

/// Spur gear: tip cylinder (radius 1, |z| ≤ 0.2, slab and tip in one exact
/// primitive) ∩ ¬bore (radius 0.25) ∩ ¬16 trapezoidal tooth gaps. Teeth are
/// centred at angles k·22.5° (so the tips reach x = ±1 and y = ±1); a gap's
/// flat bottom is at distance 0.82 from the axis (the root), half-width 0.07
/// there, widening to 0.167 at distance 1.15, beyond the tip.
fn gear() -> (Vec<Piece>, Aabb) {
    const TEETH: usize = 16;
    let mut pieces = vec![Piece::solid(zcyl(0.0, 0.0, 1.0, 0.2)), Piece::hole(zcyl(0.0, 0.0, 0.25, CUT))];
    let local = [DVec2::new(0.82, -0.07), DVec2::new(1.15, -0.167), DVec2::new(1.15, 0.167), DVec2::new(0.82, 0.07)];
    for k in 0..TEETH {
        let theta = (k as f64 + 0.5) * std::f64::consts::TAU / TEETH as f64;
        let rot = DVec2::from_angle(theta);
        let polygon = ConvexPolygon::new(local.iter().map(|v| rot.rotate(*v)).collect());
        pieces.push(Piece::hole(Primitive::Prism { polygon, z_center: 0.0, half_height: CUT }));
    }
    (pieces, centered(DVec3::new(1.0, 1.0, 0.2)))
}

/// The 32 face half-spaces of the Archimedean truncated icosahedron with
/// circumradius 1, and its 60 vertices.
///
/// From the icosahedron with vertices the cyclic permutations of
/// `(0, ±1, ±φ)` (edge 2): the truncated vertices are `(2vᵢ + vⱼ)/3` for each
/// edge `(i, j)` (cutting every edge at its thirds makes all edges 2/3 long).
/// Pentagon planes have normals `vᵢ/|vᵢ|` through the cut points around `vᵢ`;
/// hexagon planes are the icosahedron's own face planes. Everything is
/// scaled by the circumradius `|(2vᵢ + vⱼ)/3|`.
pub(super) fn truncated_icosahedron() -> (Vec<Primitive>, Vec<DVec3>) {
    let phi = 0.5 * (1.0 + 5f64.sqrt());
    let mut ico = Vec::with_capacity(12);
    for s1 in [-1.0, 1.0] {
        for s2 in [-1.0, 1.0] {
            ico.push(DVec3::new(0.0, s1, s2 * phi));
            ico.push(DVec3::new(s1, s2 * phi, 0.0));
            ico.push(DVec3::new(s2 * phi, 0.0, s1));
        }
    }
    let adjacent = |i: usize, j: usize| i != j && ((ico[i] - ico[j]).length() - 2.0).abs() < 1e-9;
    let cut = |i: usize, j: usize| (ico[i] * 2.0 + ico[j]) / 3.0;
    let rc = cut(0, (1..12).find(|&j| adjacent(0, j)).unwrap_or(1)).length();
    let mut planes = Vec::with_capacity(32);
    let mut vertices = Vec::with_capacity(60);
    for (i, v) in ico.iter().enumerate() {
        let n = v.normalize();
        let mut offset = 0.0;
        for j in (0..12).filter(|&j| adjacent(i, j)) {
            vertices.push(cut(i, j) / rc);
            offset = n.dot(cut(i, j)) / rc;
        }
        planes.push(Primitive::HalfSpace { normal: n, offset });
    }
    for i in 0..12 {
        for j in (i + 1)..12 {
            for k in (j + 1)..12 {
                if adjacent(i, j) && adjacent(j, k) && adjacent(i, k) {
                    let n = (ico[i] + ico[j] + ico[k]).normalize();
                    planes.push(Primitive::HalfSpace { normal: n, offset: n.dot(ico[i]) / rc });
                }
            }
        }
    }
    (planes, vertices)
}
