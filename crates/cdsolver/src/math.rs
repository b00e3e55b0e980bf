//! Math aliases: granstep works in `f64` end to end, with nalgebra 0.34
//! vectors at the API surface and plain structure-of-arrays `f64` slices in
//! the hot loops. parry2d-f64 0.25.3 is the last parry on nalgebra, so the
//! broad phase shares these types without conversion.

/// The scalar type of every computation.
pub type Real = f64;
/// A 2D vector (gravity, wall normals, positions at the API surface).
pub type Vec2 = nalgebra::Vector2<Real>;
/// A 2D point.
pub type Point2 = nalgebra::Point2<Real>;

/// The unit tangent of a contact frame: the normal turned by +90 degrees.
#[inline(always)]
pub fn tangent_of(nx: Real, ny: Real) -> (Real, Real) {
    (-ny, nx)
}
