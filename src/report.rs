//! How an error is said: once, with its causes. Library errors keep their own message and name
//! their cause only as `#[source]`, never in the message too; whoever shows an error to a person
//! (a notice in the window, a log line, the command line's `{:#}`) prints the chain through here.
//!
//! May use: nothing (every layer may use it).

use std::error::Error;
use std::fmt;

/// Displays an error and its chain of causes on one line, `outer: cause: root cause` (what
/// anyhow's `{:#}` prints), skipping a cause whose text its wrapper already ends with.
pub struct Chain<'a>(pub &'a (dyn Error + 'a));

impl fmt::Display for Chain<'_> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let mut shown = self.0.to_string();
        f.write_str(&shown)?;
        let mut cause = self.0.source();
        while let Some(c) = cause {
            let text = c.to_string();
            // An error that still prints its cause (a third-party one, say) is not said twice.
            if !text.is_empty() && !shown.ends_with(&text) {
                write!(f, ": {text}")?;
            }
            shown = text;
            cause = c.source();
        }
        Ok(())
    }
}

/// `err` with its causes as one line (see [`Chain`]).
pub fn chain(err: &dyn Error) -> String {
    Chain(err).to_string()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug, thiserror::Error)]
    #[error("cannot open log {0}")]
    struct Outer(String, #[source] std::io::Error);

    #[test]
    fn says_each_cause_once() {
        let io = std::io::Error::new(std::io::ErrorKind::NotFound, "No such file");
        let e = Outer("/x.clf".into(), io);
        assert_eq!(chain(&e), "cannot open log /x.clf: No such file");
    }

    #[derive(Debug, thiserror::Error)]
    #[error("robot link: {0}")]
    struct Repeats(#[source] std::io::Error);

    #[test]
    fn a_wrapper_that_prints_its_cause_is_not_repeated() {
        let e = Repeats(std::io::Error::other("refused"));
        assert_eq!(chain(&e), "robot link: refused");
    }
}
