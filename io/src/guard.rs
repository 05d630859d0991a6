//! A guard around decoders of other crates that panic on damaged input.
//!
//! Arrow's IPC reader and parquet's readers panic on some damaged files (parquet 60
//! documents `BitReader::get_vlq_int` as panicking on bad input; fuzzing found it).
//! jointplan checks what it can before handing a file to them (the blocks of an IPC
//! footer, the column chunks of a Parquet footer), and runs each call into them under
//! [`decode`]: a panic there becomes an error of the file, printed by nobody. Panics
//! anywhere else, jointplan's own included, are untouched and go to the panic hook as
//! before.

use std::cell::Cell;
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::sync::Once;

thread_local! {
    /// This thread is inside [`decode`].
    static GUARDED: Cell<bool> = const { Cell::new(false) };
}

static HOOK: Once = Once::new();

/// Runs `f`, a call into another crate's decoder; its panic comes back as `Err` with
/// the panic's message. The panic hook in place when first called keeps every other
/// panic; a guarded one prints nothing.
pub(crate) fn decode<T>(f: impl FnOnce() -> T) -> Result<T, String> {
    HOOK.call_once(|| {
        let previous = std::panic::take_hook();
        std::panic::set_hook(Box::new(move |info| {
            if !GUARDED.with(Cell::get) {
                previous(info);
            }
        }));
    });
    let was = GUARDED.with(|g| g.replace(true));
    let result = catch_unwind(AssertUnwindSafe(f));
    GUARDED.with(|g| g.set(was));
    result.map_err(|payload| {
        let message = payload
            .downcast_ref::<&str>()
            .map(|s| (*s).to_string())
            .or_else(|| payload.downcast_ref::<String>().cloned())
            .unwrap_or_else(|| "unknown cause".to_string());
        format!("the decoder failed on damaged data: {message}")
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_panic_inside_is_an_error_and_outside_is_a_panic() {
        let inside = decode(|| -> u32 { panic!("bad varint") });
        assert_eq!(
            inside,
            Err("the decoder failed on damaged data: bad varint".to_string())
        );
        assert_eq!(decode(|| 7), Ok(7));
        let outside = std::thread::spawn(|| -> u32 { panic!("a bug") }).join();
        assert!(outside.is_err());
    }
}
