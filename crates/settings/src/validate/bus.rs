//! `[bus]`: the instance prefix of every bus service.
//!
//! The same naming rule as `galfenol_bus::ServiceNames::new`, kept here so that settings never
//! depends on the bus crate.

use super::checker::Checker;
use crate::location::KeyPath;
use crate::raw::RawBus;

/// The instance, 1 to 64 letters, digits, '-', '_' or '.'.
pub(super) fn check(c: &mut Checker, key: &KeyPath, b: &RawBus) -> String {
    if !instance_name_ok(&b.instance) {
        c.fail(key.key("instance"), format!("\"{}\" must be 1 to 64 characters of letters, digits, '-', '_' or '.'", b.instance));
    }
    b.instance.clone()
}

fn instance_name_ok(instance: &str) -> bool {
    !instance.is_empty() && instance.len() <= 64 && instance.chars().all(|c| c.is_ascii_alphanumeric() || "-_.".contains(c))
}
