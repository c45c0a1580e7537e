//! Names from input files (markers, bodies, coordinates, columns) made safe to print.
//!
//! A marker file or an XML model is untrusted text: a name may carry terminal escapes, line
//! breaks or megabytes of characters. Every library message that embeds such a name passes it
//! through [`sanitize`], and the CLI does the same for what it prints itself.

/// Names longer than this many characters are clipped in messages.
pub const MAX_SHOWN_CHARS: usize = 80;

/// A name from a file made safe to print: control characters (terminal escapes, line breaks,
/// tabs) are written as `\u{…}` escapes, and a name longer than [`MAX_SHOWN_CHARS`] characters
/// keeps its first [`MAX_SHOWN_CHARS`] followed by `…(N chars)`; everything else is kept.
pub fn sanitize(name: &str) -> String {
    let mut s = String::with_capacity(name.len().min(4 * MAX_SHOWN_CHARS));
    for (shown, c) in name.chars().enumerate() {
        if shown == MAX_SHOWN_CHARS {
            s += &format!("…({} chars)", name.chars().count());
            return s;
        }
        if c.is_control() {
            s += &c.escape_unicode().to_string();
        } else {
            s.push(c);
        }
    }
    s
}

/// `text` with its control characters written as `\u{…}` escapes and nothing clipped: for
/// whole messages (a parser's error text, say) that may quote the file.
pub fn escape_controls(text: &str) -> String {
    if !text.chars().any(char::is_control) {
        return text.to_owned();
    }
    text.chars().map(|c| if c.is_control() { c.escape_unicode().to_string() } else { c.to_string() }).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn control_characters_are_escaped_and_long_names_clipped() {
        assert_eq!(sanitize("LASI"), "LASI");
        assert_eq!(sanitize("a\u{1b}[2J\nb\t"), "a\\u{1b}[2J\\u{a}b\\u{9}");
        let long = "x".repeat(10_000);
        let s = sanitize(&long);
        assert!(s.starts_with(&"x".repeat(MAX_SHOWN_CHARS)) && s.ends_with("…(10000 chars)"), "{s}");
        assert!(s.chars().count() < MAX_SHOWN_CHARS + 20);
        assert_eq!(sanitize(&"é".repeat(MAX_SHOWN_CHARS)), "é".repeat(MAX_SHOWN_CHARS));
        assert_eq!(escape_controls(&format!("{long}\u{1b}")), format!("{long}\\u{{1b}}"));
    }
}
