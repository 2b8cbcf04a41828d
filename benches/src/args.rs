//! Command-line options of the benchmarks, parsed by hand so that every bench accepts and
//! ignores what it does not know (cargo passes `--bench`, criterion-style filters and
//! options reach every target of `cargo bench -p benches -- ...`).

use std::str::FromStr;

/// The arguments a bench was started with (program name excluded).
#[derive(Debug, Clone, Default)]
pub struct BenchArgs {
    args: Vec<String>,
}

impl BenchArgs {
    /// The arguments of this process.
    pub fn from_env() -> Self {
        Self::new(std::env::args().skip(1))
    }

    /// Arguments from a list (tests).
    pub fn new<I: IntoIterator<Item = S>, S: Into<String>>(args: I) -> Self {
        Self {
            args: args.into_iter().map(Into::into).collect(),
        }
    }

    /// True when `--name` is present.
    pub fn flag(&self, name: &str) -> bool {
        self.args.iter().any(|a| a == name)
    }

    /// `--quick`: the short run (seconds instead of a minute).
    pub fn quick(&self) -> bool {
        self.flag("--quick")
    }

    /// The text after `--name` (as `--name v` or `--name=v`), the last one if repeated.
    pub fn text(&self, name: &str) -> Option<&str> {
        let mut found = None;
        let mut it = self.args.iter();
        while let Some(a) = it.next() {
            if a == name {
                found = it.next().map(String::as_str);
            } else if let Some(v) = a.strip_prefix(name).and_then(|r| r.strip_prefix('=')) {
                found = Some(v);
            }
        }
        found
    }

    /// The value after `--name`, parsed; exits with a message when it does not parse.
    pub fn value<T: FromStr>(&self, name: &str) -> Option<T> {
        let text = self.text(name)?;
        match text.parse() {
            Ok(v) => Some(v),
            Err(_) => {
                eprintln!("error: {name} {text}: not a valid value");
                std::process::exit(2);
            }
        }
    }

    /// The value after `--name`, or `default`.
    pub fn value_or<T: FromStr>(&self, name: &str, default: T) -> T {
        self.value(name).unwrap_or(default)
    }
}

/// Criterion's flags without a value (criterion 0.8).
const CRITERION_FLAGS: &[&str] = &[
    "-v",
    "--verbose",
    "--quiet",
    "-n",
    "--noplot",
    "--discard-baseline",
    "--list",
    "--ignored",
    "--exact",
    "--quick",
    "--test",
    "--bench",
    "--nocapture",
    "--show-output",
    "--include-ignored",
];
/// Criterion's options that take a value (criterion 0.8).
const CRITERION_OPTIONS: &[&str] = &[
    "-c",
    "--color",
    "--colour",
    "-s",
    "--save-baseline",
    "-b",
    "--baseline",
    "--baseline-lenient",
    "--format",
    "--profile-time",
    "--load-baseline",
    "--sample-size",
    "--warm-up-time",
    "--measurement-time",
    "--nresamples",
    "--noise-threshold",
    "--confidence-level",
    "--significance-level",
    "--plotting-backend",
    "--output-format",
];

/// The subset of `args` that criterion's own parser accepts: its flags and options (with
/// their values) and the first positional filter. An unknown `--option` is dropped with
/// the word after it when that word does not start with `-` (it is taken as its value).
pub fn criterion_args(args: &[String]) -> Vec<String> {
    let mut out = Vec::new();
    let mut positional = false;
    let mut it = args.iter().peekable();
    while let Some(a) = it.next() {
        let name = a.split_once('=').map_or(a.as_str(), |(n, _)| n);
        if CRITERION_FLAGS.contains(&name) {
            out.push(a.clone());
        } else if CRITERION_OPTIONS.contains(&name) {
            out.push(a.clone());
            if !a.contains('=')
                && let Some(v) = it.next()
            {
                out.push(v.clone());
            }
        } else if a.starts_with('-') {
            if !a.contains('=') && it.peek().is_some_and(|v| !v.starts_with('-')) {
                it.next();
            }
        } else if !positional {
            positional = true;
            out.push(a.clone());
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn unknown_arguments_are_ignored() {
        let a = BenchArgs::new(["--bench", "--quick", "filter", "--period-us", "500"]);
        assert!(a.quick());
        assert_eq!(a.value::<u64>("--period-us"), Some(500));
        assert_eq!(a.value::<u64>("--duration"), None);
        assert_eq!(a.value_or("--cpu", 1usize), 1);
    }

    #[test]
    fn criterion_sees_only_its_own_arguments() {
        let a: Vec<String> = [
            "--bench",
            "--quick",
            "--duration",
            "60",
            "--load",
            "--sample-size",
            "10",
            "can",
            "--only=x",
            "extra",
        ]
        .map(String::from)
        .to_vec();
        assert_eq!(
            criterion_args(&a),
            ["--bench", "--quick", "--sample-size", "10", "can"].map(String::from)
        );
    }

    #[test]
    fn equals_form_and_last_wins() {
        let a = BenchArgs::new(["--cpu=0", "--cpu", "1", "--priority=90"]);
        assert_eq!(a.value::<usize>("--cpu"), Some(1));
        assert_eq!(a.value::<u8>("--priority"), Some(90));
        assert!(!a.quick());
    }
}
