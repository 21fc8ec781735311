//! Fatal errors as the command line shows them: the library's message with the flag to use in place of
//! the setting it names, on stderr, and with `--json` as `{"error": {"kind", "message", "path"}}` on stdout.

use std::process::ExitCode;

use meshlight::error::{Hint, Setting};
use meshlight::Error;

use crate::args::Global;

/// A fatal error: text on stderr, and with `--json` also `{"error": {...}}` on stdout for scripts. The exit
/// code follows the error's kind (2, or 70 for a bug).
pub fn fail(g: &Global, e: &Error) -> ExitCode {
    let text = message(e);
    eprintln!("meshlight: error: {text}");
    if g.json {
        print_json_error(e.kind().name(), &text, e.path());
    }
    ExitCode::from(e.kind().exit_code())
}

/// The error in the command line's words: the library names a setting or a way out, this names the flag.
fn message(e: &Error) -> String {
    use meshlight::error::{MemoryError, UsageError};
    let mut s = match e {
        Error::Usage(UsageError {
            setting: Some(setting),
            msg,
            ..
        }) => format!("{}: {msg}", flag(*setting)),
        Error::Memory(MemoryError {
            what, needed, limit, ..
        }) => {
            format!("{what} needs {needed} bytes of memory, more than --memory-limit {limit} bytes")
        }
        e => e.to_string(),
    };
    if let Some(h) = e.hint() {
        s.push_str(&format!(" ({})", hint(h)));
    }
    s
}

fn flag(s: Setting) -> &'static str {
    match s {
        Setting::Reduction => "--reduction",
        Setting::ProxyReduction => "--proxy-reduction",
        Setting::Iterations => "--iterations",
        Setting::Width => "--width",
        Setting::Height => "--height",
        Setting::ReportSamples => "--report-spp",
        Setting::Samples => "--spp",
        Setting::Passes => "--passes",
        Setting::Threads => "--threads",
        Setting::Generation => "--generation",
        Setting::Detail => "--detail",
        Setting::Size => "--size",
        Setting::MeshVertices => "--mesh-vertices",
        Setting::Camera => "--camera",
    }
}

fn hint(h: Hint) -> String {
    match h {
        Hint::Force => "use --force to replace it".into(),
        Hint::AllowOutsidePaths => "--allow-outside-paths reads it anyway".into(),
        Hint::GatherImportance(Some(g)) => format!("run `meshlight importance --generation {g}` first"),
        Hint::GatherImportance(None) => "run `meshlight importance` first".into(),
        Hint::Reduce => "run `meshlight reduce` first".into(),
        Hint::SmallerProxy => "pre-decimate further, or raise --memory-limit".into(),
    }
}

pub fn print_json_error(kind: &str, message: &str, path: Option<&std::path::Path>) {
    let v = serde_json::json!({ "error": { "kind": kind, "message": message, "path": path } });
    println!("{v}");
}
