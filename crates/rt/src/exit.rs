//! One exit-status convention for every binary of the project: 0 done, 1 failed (the
//! run went wrong, or ran and did not succeed), 2 refused input (nothing was done; clap's
//! own usage errors exit 2 too). A binary's `main` returns [`finish`] of its result.

use std::process::ExitCode;

/// Input refused before anything was done: an argument, a file's content, a request
/// that cannot be met (exit status 2). Anywhere in an error's chain, it decides the status.
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct Refused(pub String);

impl Refused {
    pub fn new(why: impl Into<String>) -> Self {
        Self(why.into())
    }
}

/// The exit status of `result`; an error is printed as `program: error: cause: ...`.
/// `Ok(false)` is a run that ended without success (its own output says why).
pub fn finish(program: &str, result: anyhow::Result<bool>) -> ExitCode {
    finish_refusing::<Refused>(program, result)
}

/// [`finish`], where a library's own error type `E` (one that only ever means "this
/// request is refused") anywhere in the chain is refused input too.
pub fn finish_refusing<E>(program: &str, result: anyhow::Result<bool>) -> ExitCode
where
    E: std::error::Error + 'static,
{
    match result {
        Ok(true) => ExitCode::SUCCESS,
        Ok(false) => ExitCode::FAILURE,
        Err(e) => {
            eprintln!("{program}: {e:#}");
            ExitCode::from(status_of::<E>(&e))
        }
    }
}

/// 2 when `e` is, or was caused by, a [`Refused`] or an `E`; 1 otherwise.
pub fn status_of<E: std::error::Error + 'static>(e: &anyhow::Error) -> u8 {
    if e.chain().any(|c| c.is::<Refused>() || c.is::<E>()) {
        2
    } else {
        1
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn refused_input_exits_2_wherever_it_sits_in_the_chain_and_anything_else_1() {
        let refused = anyhow::Error::new(Refused::new("--seeds must be at least 1"));
        assert_eq!(status_of::<Refused>(&refused), 2);
        let wrapped =
            anyhow::Error::new(Refused::new("no plan")).context("planning pick-sugar.toml");
        assert_eq!(status_of::<Refused>(&wrapped), 2);
        assert_eq!(format!("{wrapped:#}"), "planning pick-sugar.toml: no plan");
        let io = anyhow::Error::new(std::io::Error::other("disk gone")).context("writing");
        assert_eq!(status_of::<Refused>(&io), 1);
        assert_eq!(status_of::<std::io::Error>(&io), 2);
    }
}
