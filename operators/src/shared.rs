//! [`Shared`]: one record read by several operators without a copy for each.
//!
//! A timely stream that feeds several operators hands each one a clone of every
//! container. For a record with strings and vectors in it (a robot's [`Perceived`]
//! tick, say) that is a deep copy per consumer; wrapped in `Shared` it is a reference
//! count. It serializes as the record itself, so it may still cross a worker or
//! process boundary (each side then holds its own copy).
//!
//! [`Perceived`]: crate::memory::Perceived

use std::ops::Deref;
use std::sync::Arc;

use serde::{Deserialize, Deserializer, Serialize, Serializer};

/// A record behind a reference count; see the module docs.
#[derive(Debug, PartialEq)]
pub struct Shared<T>(Arc<T>);

impl<T> Shared<T> {
    /// Wraps a record.
    pub fn new(record: T) -> Self {
        Self(Arc::new(record))
    }
}

impl<T> Clone for Shared<T> {
    fn clone(&self) -> Self {
        Self(Arc::clone(&self.0))
    }
}

impl<T> Deref for Shared<T> {
    type Target = T;

    fn deref(&self) -> &T {
        &self.0
    }
}

impl<T> From<T> for Shared<T> {
    fn from(record: T) -> Self {
        Self::new(record)
    }
}

impl<T: Serialize> Serialize for Shared<T> {
    fn serialize<S: Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        self.0.serialize(serializer)
    }
}

impl<'de, T: Deserialize<'de>> Deserialize<'de> for Shared<T> {
    fn deserialize<D: Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        T::deserialize(deserializer).map(Self::new)
    }
}

#[cfg(test)]
mod tests {
    use super::Shared;

    /// (That it crosses a worker boundary as the record itself is checked with
    /// timely's serializer in the integration tests' `wire.rs`.)
    #[test]
    fn clones_share_one_record() {
        let a = Shared::new(vec!["r1".to_string(), "box3".to_string()]);
        let b = a.clone();
        assert!(std::ptr::eq(&*a, &*b), "a clone is the same record");
        assert_eq!(b, Shared::new(vec!["r1".to_string(), "box3".to_string()]));
    }
}
