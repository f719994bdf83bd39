//! Seeded fixtures shared by the unit tests and the criterion benches (feature `test-utils`).

/// A tiny deterministic generator (64-bit LCG, high bits out), so fixtures need no dependency.
#[derive(Debug, Clone)]
pub struct Lcg(u64);

impl Lcg {
    /// A generator from a seed.
    pub fn new(seed: u64) -> Self {
        Lcg(seed.wrapping_mul(0x9E37_79B9_7F4A_7C15).wrapping_add(1))
    }
    /// The next 32 random bits.
    #[allow(clippy::should_implement_trait)] // an infinite generator, not an Iterator
    pub fn next(&mut self) -> u32 {
        self.0 = self.0.wrapping_mul(6_364_136_223_846_793_005).wrapping_add(1_442_695_040_888_963_407);
        (self.0 >> 32) as u32
    }
    /// A uniform float in `[lo, hi)`.
    pub fn uniform(&mut self, lo: f32, hi: f32) -> f32 {
        lo + (hi - lo) * (self.next() as f32 / 4_294_967_296.0)
    }
}

/// `n` points uniform in a cube of half-width `scale`.
pub fn lcg_points(rng: &mut Lcg, n: usize, scale: f32) -> Vec<[f32; 3]> {
    (0..n).map(|_| [rng.uniform(-scale, scale), rng.uniform(-scale, scale), rng.uniform(-scale, scale)]).collect()
}

/// A LiDAR-like scan: `n` points on a ground plane with bumps plus a few vertical walls, around
/// the origin out to `radius` metres, denser near the sensor as a spinning LiDAR is.
pub fn lidar_like_scan(seed: u64, n: usize, radius: f32) -> Vec<[f32; 3]> {
    let mut rng = Lcg::new(seed);
    (0..n)
        .map(|i| {
            let r = 2.0 + (radius - 2.0) * rng.uniform(0.0, 1.0).powi(2);
            let a = rng.uniform(0.0, std::f32::consts::TAU);
            let (x, y) = (r * a.cos(), r * a.sin());
            if i % 5 == 0 {
                // a wall segment: a vertical sheet at a fixed x
                let wx = (x / 8.0).round() * 8.0 + 0.3;
                [wx, y, rng.uniform(-1.7, 1.5)]
            } else {
                [x, y, -1.7 + 0.1 * (x * 0.3).sin() + 0.05 * (y * 0.5).cos() + rng.uniform(-0.02, 0.02)]
            }
        })
        .collect()
}

/// Voxel coordinates (batch 0, unique, shuffled) of [`lidar_like_scan`] at `voxel` metres.
pub fn lidar_like_voxels(seed: u64, n_points: usize, voxel: f64) -> Vec<[i32; 4]> {
    let pts = lidar_like_scan(seed, n_points, 40.0);
    let mut coords = crate::voxelize(&pts, [voxel; 3]).expect("finite fixture").coords;
    let mut rng = Lcg::new(seed ^ 0xABCD);
    for i in (1..coords.len()).rev() {
        let j = rng.next() as usize % (i + 1);
        coords.swap(i, j);
    }
    coords
}
