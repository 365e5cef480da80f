//! Scene geometry and ray-cast cameras: primitives with colours, a pinhole camera, Lambertian
//! shading under one directional light plus ambient. Enough to give a policy overhead and wrist
//! views of the workspace at any resolution; not a photoreal renderer. Units: mm.

use nalgebra::{Isometry3, Point3, Unit, Vector3};
use tactile_io::payload::RgbImage;

/// A solid primitive.
#[derive(Clone, Debug, PartialEq)]
pub enum Shape {
    /// An infinite plane through `point` with unit `normal` (the table).
    Plane {
        /// A point on the plane.
        point: Point3<f64>,
        /// Its normal.
        normal: Unit<Vector3<f64>>,
    },
    /// A sphere.
    Sphere {
        /// Centre.
        center: Point3<f64>,
        /// Radius.
        radius: f64,
    },
    /// An oriented box.
    Cuboid {
        /// World-from-box pose (box centred at its origin).
        pose: Isometry3<f64>,
        /// Half extents along its axes.
        half: Vector3<f64>,
    },
    /// A capsule: the points within `radius` of the segment `a`-`b` (arm links, pens).
    Capsule {
        /// One end of the axis.
        a: Point3<f64>,
        /// The other end.
        b: Point3<f64>,
        /// Radius.
        radius: f64,
    },
}

/// A primitive with a colour.
#[derive(Clone, Debug, PartialEq)]
pub struct Object {
    /// Geometry.
    pub shape: Shape,
    /// Linear RGB albedo, 0..1.
    pub colour: [f64; 3],
}

/// Everything the cameras see.
#[derive(Clone, Debug, PartialEq)]
pub struct Scene {
    /// The objects.
    pub objects: Vec<Object>,
    /// Direction towards the light (unit).
    pub light_dir: Unit<Vector3<f64>>,
    /// Ambient fraction.
    pub ambient: f64,
    /// Colour of rays that hit nothing.
    pub sky: [f64; 3],
}

impl Default for Scene {
    fn default() -> Self {
        Self {
            objects: Vec::new(),
            light_dir: Unit::new_normalize(Vector3::new(0.3, -0.2, 1.0)),
            ambient: 0.3,
            sky: [0.75, 0.8, 0.9],
        }
    }
}

/// A ray hit: distance along the ray and the outward normal there.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Hit {
    /// Distance along the (unit) ray direction.
    pub t: f64,
    /// Unit outward normal.
    pub normal: Vector3<f64>,
}

const EPS: f64 = 1e-9;

impl Shape {
    /// A sphere enclosing a bounded shape (`None` for the plane).
    fn bounds(&self) -> Option<(Point3<f64>, f64)> {
        match self {
            Shape::Plane { .. } => None,
            Shape::Sphere { center, radius } => Some((*center, *radius)),
            Shape::Cuboid { pose, half } => Some((Point3::from(pose.translation.vector), half.norm())),
            Shape::Capsule { a, b, radius } => Some((nalgebra::center(a, b), (b - a).norm() / 2.0 + radius)),
        }
    }

    /// First intersection of the ray `origin + t dir` (unit `dir`) with `t > EPS`.
    pub fn intersect(&self, origin: &Point3<f64>, dir: &Vector3<f64>) -> Option<Hit> {
        // Cheap rejection: rays that pass outside the bounding sphere miss the shape.
        if let Some((c, r)) = self.bounds() {
            let oc = c - origin;
            let along = oc.dot(dir);
            if oc.norm_squared() - along * along > r * r || (along < -r && oc.norm_squared() > r * r) {
                return None;
            }
        }
        match self {
            Shape::Plane { point, normal } => {
                let denom = dir.dot(normal);
                if denom.abs() < EPS {
                    return None;
                }
                let t = (point - origin).dot(normal) / denom;
                (t > EPS)
                    .then(|| Hit { t, normal: if denom < 0.0 { normal.into_inner() } else { -normal.into_inner() } })
            }
            Shape::Sphere { center, radius } => sphere_hit(origin, dir, center, *radius),
            Shape::Cuboid { pose, half } => {
                let o = pose.inverse_transform_point(origin);
                let d = pose.inverse_transform_vector(dir);
                let (mut t0, mut t1) = (f64::NEG_INFINITY, f64::INFINITY);
                let mut axis = 0;
                let mut sign = 1.0;
                for i in 0..3 {
                    if d[i].abs() < EPS {
                        if o[i].abs() > half[i] {
                            return None;
                        }
                        continue;
                    }
                    let (mut a, mut b) = ((-half[i] - o[i]) / d[i], (half[i] - o[i]) / d[i]);
                    let mut s = -1.0;
                    if a > b {
                        std::mem::swap(&mut a, &mut b);
                        s = 1.0;
                    }
                    if a > t0 {
                        t0 = a;
                        axis = i;
                        sign = s;
                    }
                    t1 = t1.min(b);
                }
                if t0 > t1 || t0 <= EPS {
                    return None;
                }
                let mut n = Vector3::zeros();
                n[axis] = sign;
                Some(Hit { t: t0, normal: pose.transform_vector(&n) })
            }
            Shape::Capsule { a, b, radius } => capsule_hit(origin, dir, a, b, *radius),
        }
    }
}

fn sphere_hit(origin: &Point3<f64>, dir: &Vector3<f64>, center: &Point3<f64>, radius: f64) -> Option<Hit> {
    let oc = origin - center;
    let b = oc.dot(dir);
    let c = oc.norm_squared() - radius * radius;
    let disc = b * b - c;
    if disc < 0.0 {
        return None;
    }
    let sq = disc.sqrt();
    let t = if -b - sq > EPS { -b - sq } else { -b + sq };
    (t > EPS).then(|| Hit { t, normal: ((origin + dir * t) - center) / radius })
}

fn capsule_hit(origin: &Point3<f64>, dir: &Vector3<f64>, a: &Point3<f64>, b: &Point3<f64>, r: f64) -> Option<Hit> {
    let ba = b - a;
    let oa = origin - a;
    let baba = ba.norm_squared();
    let mut best: Option<Hit> = None;
    if baba > EPS {
        // Infinite cylinder around the axis, then keep hits between the end caps.
        let bard = ba.dot(dir);
        let baoa = ba.dot(&oa);
        let k2 = baba - bard * bard;
        let k1 = baba * oa.dot(dir) - baoa * bard;
        let k0 = baba * oa.norm_squared() - baoa * baoa - r * r * baba;
        let h = k1 * k1 - k2 * k0;
        if h >= 0.0 && k2.abs() > EPS {
            let t = (-k1 - h.sqrt()) / k2;
            let y = baoa + t * bard;
            if t > EPS && y > 0.0 && y < baba {
                let p = origin + dir * t;
                let axis_pt = a + ba * (y / baba);
                best = Some(Hit { t, normal: (p - axis_pt) / r });
            }
        }
    }
    for cap in [a, b] {
        if let Some(hit) = sphere_hit(origin, dir, cap, r)
            && best.is_none_or(|h| hit.t < h.t)
        {
            best = Some(hit);
        }
    }
    best
}

impl Scene {
    /// The nearest hit and the object hit.
    pub fn cast(&self, origin: &Point3<f64>, dir: &Vector3<f64>) -> Option<(Hit, &Object)> {
        let mut best: Option<(Hit, &Object)> = None;
        for o in &self.objects {
            if let Some(h) = o.shape.intersect(origin, dir)
                && best.is_none_or(|(b, _)| h.t < b.t)
            {
                best = Some((h, o));
            }
        }
        best
    }

    /// Colour seen along a ray.
    pub fn shade(&self, origin: &Point3<f64>, dir: &Vector3<f64>) -> [f64; 3] {
        let all: Vec<&Object> = self.objects.iter().collect();
        self.shade_among(&all, origin, dir)
    }

    /// Colour seen along a ray, considering only `objects` (a culled subset of the scene).
    fn shade_among(&self, objects: &[&Object], origin: &Point3<f64>, dir: &Vector3<f64>) -> [f64; 3] {
        let mut best: Option<(Hit, &Object)> = None;
        for o in objects {
            if let Some(h) = o.shape.intersect(origin, dir)
                && best.is_none_or(|(b, _)| h.t < b.t)
            {
                best = Some((h, *o));
            }
        }
        match best {
            None => self.sky,
            Some((hit, obj)) => {
                let lambert = hit.normal.dot(&self.light_dir).max(0.0);
                let k = self.ambient + (1.0 - self.ambient) * lambert;
                obj.colour.map(|c| (c * k).clamp(0.0, 1.0))
            }
        }
    }
}

/// A pinhole camera: looks along its +z, image x to the right (+x), image y down (+y).
#[derive(Clone, Debug, PartialEq)]
pub struct Camera {
    /// World-from-camera pose.
    pub pose: Isometry3<f64>,
    /// Horizontal field of view, rad.
    pub fov_x_rad: f64,
    /// Image width, pixels.
    pub width: u32,
    /// Image height, pixels.
    pub height: u32,
}

impl Camera {
    /// A camera at `eye` looking at `target`, with `up` roughly up in the image.
    pub fn look_at(
        eye: Point3<f64>,
        target: Point3<f64>,
        up: Vector3<f64>,
        fov_x_deg: f64,
        width: u32,
        height: u32,
    ) -> Self {
        let pose = tactile_io::kinematics::look_at(eye, target, up);
        Self { pose, fov_x_rad: fov_x_deg.to_radians(), width: width.max(1), height: height.max(1) }
    }

    /// Focal length in pixels.
    pub fn focal_px(&self) -> f64 {
        0.5 * f64::from(self.width) / (0.5 * self.fov_x_rad).tan()
    }

    /// The pixel box `[u0, u1) x [v0, v1)` outside which a bounded shape cannot appear (its
    /// bounding sphere's projection, padded by a pixel), or the whole image when unbounded or
    /// near the camera.
    fn screen_box(&self, shape: &Shape) -> [usize; 4] {
        let (w, h) = (self.width as usize, self.height as usize);
        let all = [0, w, 0, h];
        let Some((c, r)) = shape.bounds() else { return all };
        let p = self.pose.inverse_transform_point(&c);
        if p.z <= r * 1.05 {
            return all;
        }
        let f = self.focal_px();
        // The projected circle's radius, enlarged for the sphere's perspective bulge.
        let rp = f * r / (p.z * p.z - r * r).sqrt() + 1.0;
        let (cu, cv) = (f * p.x / p.z + w as f64 / 2.0, f * p.y / p.z + h as f64 / 2.0);
        let clamp = |x: f64, hi: usize| x.clamp(0.0, hi as f64) as usize;
        [clamp(cu - rp, w), clamp(cu + rp + 1.0, w), clamp(cv - rp, h), clamp(cv + rp + 1.0, h)]
    }

    /// Renders the scene.
    pub fn render(&self, scene: &Scene) -> RgbImage {
        let (w, h) = (self.width as usize, self.height as usize);
        let f = self.focal_px();
        let origin = Point3::from(self.pose.translation.vector);
        let boxes: Vec<[usize; 4]> = scene.objects.iter().map(|o| self.screen_box(&o.shape)).collect();
        let mut candidates: Vec<&Object> = Vec::with_capacity(scene.objects.len());
        let mut data = Vec::with_capacity(w * h * 3);
        for v in 0..h {
            for u in 0..w {
                // Only objects whose projection covers this pixel can be hit by its ray.
                candidates.clear();
                let covers = |b: &&[usize; 4]| u >= b[0] && u < b[1] && v >= b[2] && v < b[3];
                candidates.extend(scene.objects.iter().zip(&boxes).filter(|(_, b)| covers(b)).map(|(o, _)| o));
                let d_cam =
                    Vector3::new((u as f64 + 0.5 - w as f64 / 2.0) / f, (v as f64 + 0.5 - h as f64 / 2.0) / f, 1.0);
                let dir = (self.pose.rotation * d_cam).normalize();
                for c in scene.shade_among(&candidates, &origin, &dir) {
                    // Shades are clamped to [0, 1]: + 0.5 and truncation is `round` here.
                    data.push((c * 255.0 + 0.5) as u8);
                }
            }
        }
        RgbImage::new(self.width, self.height, data).unwrap_or_else(|e| unreachable!("{e}"))
    }
}
