//! `ceusp`: the command-line tool of ceusp-edge.
//!
//! One subcommand per stage of the pipeline; each lives in its own module under
//! `crates/ceusp-cli/src/cli/` and owns its arguments, so new stages slot in as new variants of
//! [`cli::Command`].

mod cli;

use clap::Parser;

fn main() -> std::process::ExitCode {
    let args = cli::Cli::parse();
    match cli::run(args) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("{}", error_chain(e.as_ref()));
            std::process::ExitCode::FAILURE
        }
    }
}

/// `error: …` and one `caused by: …` line per source whose message the line above does
/// not already contain (most of our errors quote their source; repeating it is noise).
fn error_chain(e: &dyn std::error::Error) -> String {
    let mut out = format!("error: {e}");
    let mut shown = e.to_string();
    let mut src = e.source();
    while let Some(s) = src {
        let text = s.to_string();
        if !shown.contains(&text) {
            out += &format!("\n  caused by: {text}");
        }
        shown = text;
        src = s.source();
    }
    out
}

#[cfg(test)]
mod tests {
    #[derive(Debug)]
    struct Wrap(std::io::Error, bool);
    impl std::fmt::Display for Wrap {
        fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
            if self.1 {
                write!(f, "reading t.bin: {}", self.0)
            } else {
                f.write_str("reading t.bin failed")
            }
        }
    }
    impl std::error::Error for Wrap {
        fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
            Some(&self.0)
        }
    }

    #[test]
    fn a_cause_already_quoted_is_not_repeated() {
        let quoted = Wrap(std::io::Error::other("disk full"), true);
        assert_eq!(
            super::error_chain(&quoted),
            "error: reading t.bin: disk full"
        );
        let bare = Wrap(std::io::Error::other("disk full"), false);
        assert_eq!(
            super::error_chain(&bare),
            "error: reading t.bin failed\n  caused by: disk full"
        );
    }
}
