//! The contact set: this step's contacts in key order, with the state that
//! persists across steps (impulses for the warm start, the bond memory).
//!
//! A contact is identified by its key: `(i << 32) | j` for disks `i < j`,
//! `(i << 32) | WALL_BIT | w` for disk `i` against wall `w`. Contacts are
//! generated row by row in key order, so last step's set (the warm-start
//! store) is matched by a single merge pass, and neither the broad phase nor
//! the order of its output can change a result.

use serde::{Deserialize, Serialize};

/// Marks a wall in the low half of a contact key.
pub const WALL_BIT: u32 = 1 << 31;

/// Key of the contact between disks `i < j`.
#[inline]
pub fn disk_key(i: u32, j: u32) -> u64 {
    ((i as u64) << 32) | j as u64
}

/// Key of the contact between disk `i` and wall `w`.
#[inline]
pub fn wall_key(i: u32, w: u32) -> u64 {
    ((i as u64) << 32) | (WALL_BIT | w) as u64
}

/// Splits a key into `(i, j, is_wall)`; `j` is a wall index when `is_wall`.
#[inline]
pub fn split_key(key: u64) -> (u32, u32, bool) {
    let i = (key >> 32) as u32;
    let low = key as u32;
    (i, low & !WALL_BIT, low & WALL_BIT != 0)
}

/// Contacts of one step, structure of arrays, sorted by key.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct ContactSet {
    /// Pair identity (see the module header).
    pub key: Vec<u64>,
    /// Unit normal from body j (or the wall) to body i.
    pub nx: Vec<f64>,
    /// Unit normal from body j (or the wall) to body i.
    pub ny: Vec<f64>,
    /// Gap on the predicted configuration, in metres (negative: overlap).
    pub gap: Vec<f64>,
    /// Normal impulse R_n = h f_n over the step, in N s (positive: compression).
    pub normal_impulse: Vec<f64>,
    /// Tangential impulse R_t over the step, in N s, along t = n turned by +90 degrees.
    pub tangent_impulse: Vec<f64>,
    /// Cohesion threshold F_c of the pair in this step, in N (0 if not cohesive).
    pub cohesion_threshold: Vec<f64>,
    /// Whether the pair is bonded after this step (bond memory).
    pub bonded: Vec<bool>,
}

impl ContactSet {
    /// Number of contacts.
    pub fn len(&self) -> usize {
        self.key.len()
    }

    /// True when there is no contact.
    pub fn is_empty(&self) -> bool {
        self.key.is_empty()
    }

    /// Removes every contact, keeping the allocations.
    pub fn clear(&mut self) {
        self.key.clear();
        self.nx.clear();
        self.ny.clear();
        self.gap.clear();
        self.normal_impulse.clear();
        self.tangent_impulse.clear();
        self.cohesion_threshold.clear();
        self.bonded.clear();
    }

    /// Appends a contact with no history (keys must arrive in increasing order).
    #[inline]
    pub fn push(&mut self, key: u64, nx: f64, ny: f64, gap: f64) {
        debug_assert!(self.key.last().is_none_or(|&k| k < key));
        self.key.push(key);
        self.nx.push(nx);
        self.ny.push(ny);
        self.gap.push(gap);
        self.normal_impulse.push(0.0);
        self.tangent_impulse.push(0.0);
        self.cohesion_threshold.push(0.0);
        self.bonded.push(false);
    }

    /// Appends a contact's geometry only (keys in increasing order); the
    /// narrow phase then calls [`ContactSet::zero_history`] once, which is
    /// half the pushes per contact of [`ContactSet::push`].
    #[inline]
    pub fn push_geometry(&mut self, key: u64, nx: f64, ny: f64, gap: f64) {
        debug_assert!(self.key.last().is_none_or(|&k| k < key));
        self.key.push(key);
        self.nx.push(nx);
        self.ny.push(ny);
        self.gap.push(gap);
    }

    /// Gives every contact pushed by [`ContactSet::push_geometry`] no history
    /// (zero impulses, no bond).
    pub fn zero_history(&mut self) {
        let n = self.key.len();
        self.normal_impulse.resize(n, 0.0);
        self.tangent_impulse.resize(n, 0.0);
        self.cohesion_threshold.resize(n, 0.0);
        self.bonded.resize(n, false);
    }

    /// Appends `other`'s contacts, whose keys must all be above this set's.
    pub fn append(&mut self, other: &ContactSet) {
        debug_assert!(match (self.key.last(), other.key.first()) {
            (Some(&a), Some(&b)) => a < b,
            _ => true,
        });
        self.key.extend_from_slice(&other.key);
        self.nx.extend_from_slice(&other.nx);
        self.ny.extend_from_slice(&other.ny);
        self.gap.extend_from_slice(&other.gap);
        self.normal_impulse.extend_from_slice(&other.normal_impulse);
        self.tangent_impulse
            .extend_from_slice(&other.tangent_impulse);
        self.cohesion_threshold
            .extend_from_slice(&other.cohesion_threshold);
        self.bonded.extend_from_slice(&other.bonded);
    }

    /// Copies impulses and bond state from `previous` for the pairs that
    /// persist (both sets sorted by key). Returns how many persisted.
    /// `self` may hold a key range of a step's contacts (a part of the
    /// detection): the merge starts at its first key.
    pub fn inherit(&mut self, previous: &ContactSet, warm_start: bool) -> usize {
        let Some(&first) = self.key.first() else {
            return 0;
        };
        let (mut a, mut b, mut matched) =
            (0usize, previous.key.partition_point(|&k| k < first), 0usize);
        while a < self.key.len() && b < previous.key.len() {
            let (ka, kb) = (self.key[a], previous.key[b]);
            if ka < kb {
                a += 1;
            } else if kb < ka {
                b += 1;
            } else {
                if warm_start {
                    self.normal_impulse[a] = previous.normal_impulse[b];
                    self.tangent_impulse[a] = previous.tangent_impulse[b];
                }
                self.bonded[a] = previous.bonded[b];
                matched += 1;
                a += 1;
                b += 1;
            }
        }
        matched
    }

    /// Index of the contact with this key, if any.
    pub fn find(&self, key: u64) -> Option<usize> {
        self.key.binary_search(&key).ok()
    }

    /// Number of bonded pairs.
    pub fn bonded_count(&self) -> usize {
        self.bonded.iter().filter(|&&b| b).count()
    }
}
