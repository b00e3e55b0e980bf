//! Measurements on a deposit: its height H and a spatial order of grains.

use crate::bodies::BodySet;

/// Height H of a step: the mean, over vertical strips one `d` wide across
/// `[0, width)`, of the highest grain top (y + r) in each strip; strips with
/// no grain centre are skipped. Fixed grains are ignored. In metres.
pub fn measure_height(bodies: &BodySet, width: f64, d: f64) -> f64 {
    let strips = ((width / d).floor() as usize).max(1);
    let mut top = vec![f64::NEG_INFINITY; strips];
    for i in 0..bodies.len() {
        if bodies.fixed[i] || bodies.x[i] < 0.0 || bodies.x[i] >= width {
            continue;
        }
        let s = ((bodies.x[i] / d) as usize).min(strips - 1);
        top[s] = top[s].max(bodies.y[i] + bodies.radius[i]);
    }
    let filled: Vec<f64> = top.into_iter().filter(|t| t.is_finite()).collect();
    if filled.is_empty() {
        return 0.0;
    }
    filled.iter().sum::<f64>() / filled.len() as f64
}

/// A spatial order of the disks: moving disks first, sorted by cells of
/// side `cell` in row-major order (rows of cells bottom to top, cells left
/// to right), then fixed disks in their current order. Neighbours in space
/// become neighbours in memory, which the solver's sweeps like.
pub fn spatial_order(bodies: &BodySet, cell: f64) -> Vec<usize> {
    let n = bodies.len();
    let (mut xmin, mut ymin) = (f64::MAX, f64::MAX);
    for i in 0..n {
        xmin = xmin.min(bodies.x[i]);
        ymin = ymin.min(bodies.y[i]);
    }
    let mut moving: Vec<(u64, u64, usize)> = (0..n)
        .filter(|&i| !bodies.fixed[i])
        .map(|i| {
            let cx = ((bodies.x[i] - xmin) / cell) as u64;
            let cy = ((bodies.y[i] - ymin) / cell) as u64;
            (cy, cx, i)
        })
        .collect();
    moving.sort_unstable();
    let mut order: Vec<usize> = moving.into_iter().map(|(_, _, i)| i).collect();
    order.extend((0..n).filter(|&i| bodies.fixed[i]));
    order
}
