//! The two guards every reader puts around untrusted input: [`no_panic`] turns a panic inside
//! a parsing dependency (ply-rs, png, exr, quick-xml, flate2) into an error naming the file,
//! and [`check_fits`] refuses a header whose claimed counts cannot fit in the bytes that
//! follow it, before anything is allocated for the claim.

use std::fmt::Display;
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::Path;

use super::error::IoError;

/// Runs a parser step; a panic inside it becomes `{format} … {what} panicked` for `path`.
pub(crate) fn no_panic<T>(
    path: &Path,
    format: &'static str,
    what: impl Display,
    f: impl FnOnce() -> T,
) -> Result<T, IoError> {
    catch_unwind(AssertUnwindSafe(f))
        .map_err(|_| IoError::corrupt(path, format, format!("{what} panicked")))
}

/// Refuses a claim that needs at least `needed` bytes when only `available` are left; the
/// error's detail is `message(needed, available)` (each reader words its own claim).
pub(crate) fn check_fits(
    path: &Path,
    format: &'static str,
    needed: u128,
    available: u128,
    message: impl FnOnce(u128, u128) -> String,
) -> Result<(), IoError> {
    if needed > available {
        return Err(IoError::corrupt(path, format, message(needed, available)));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_panic_becomes_an_error_naming_the_file() {
        let p = Path::new("dir/f.ply");
        assert_eq!(no_panic(p, "PLY", "parser", || 3).unwrap(), 3);
        let e = no_panic(p, "PLY", "parser", || -> u8 { panic!("inside") }).unwrap_err();
        let m = e.to_string();
        assert!(
            m.starts_with("dir/f.ply") && m.ends_with("truncated or corrupt PLY (parser panicked)"),
            "{m}"
        );
        assert!(!m.contains('\n'));
    }

    #[test]
    fn claims_that_do_not_fit_are_refused_with_the_readers_words() {
        let p = Path::new("f.bgeo");
        assert!(check_fits(p, "BGEO", 10, 10, |_, _| unreachable!()).is_ok());
        let e = check_fits(p, "BGEO", 11, 10, |n, a| format!("needs {n}, has {a}")).unwrap_err();
        assert!(
            e.to_string() == "f.bgeo: truncated or corrupt BGEO (needs 11, has 10)",
            "{e}"
        );
    }
}
