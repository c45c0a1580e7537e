//! Expected tensor shapes: fixed sizes, named free sizes and named fixed sizes, written as
//! patterns such as `"[N, 3]"` or `"[J=20, 8]"` so that an error shows what was expected.

use std::fmt;

/// One expected dimension.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Dim {
    /// Any size; the name is for messages (`N`, `V`).
    Any(String),
    /// Exactly this size; the name (may be empty) is for messages (`J=20`).
    Is(String, usize),
}

impl Dim {
    /// Any size, named `name` in messages.
    pub fn any(name: impl Into<String>) -> Dim {
        Dim::Any(name.into())
    }

    /// Exactly `size`, shown as `name=size` in messages.
    pub fn is(name: impl Into<String>, size: usize) -> Dim {
        Dim::Is(name.into(), size)
    }

    /// Exactly `size`, unnamed.
    pub fn fixed(size: usize) -> Dim {
        Dim::Is(String::new(), size)
    }

    fn matches(&self, n: usize) -> bool {
        match self {
            Dim::Any(_) => true,
            Dim::Is(_, v) => *v == n,
        }
    }

    fn parse(token: &str) -> Dim {
        let token = token.trim();
        if let Ok(n) = token.parse::<usize>() {
            return Dim::fixed(n);
        }
        if let Some((name, n)) = token.rsplit_once('=') {
            if let Ok(n) = n.trim().parse::<usize>() {
                return Dim::is(name.trim(), n);
            }
        }
        Dim::any(token)
    }
}

impl fmt::Display for Dim {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Dim::Any(n) => f.write_str(n),
            Dim::Is(n, v) if n.is_empty() => write!(f, "{v}"),
            Dim::Is(n, v) => write!(f, "{n}={v}"),
        }
    }
}

/// An expected shape: a list of [`Dim`]s, or any shape at all.
///
/// Converts from a pattern string (`"[N, 3]"`: numbers are fixed sizes, `NAME=number` a named
/// fixed size, anything else a named free size), from exact sizes (`[64, 48]`, `&[usize]`) and
/// from a `Vec<Dim>`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Shape(Option<Vec<Dim>>);

impl Shape {
    /// Any rank and any sizes.
    pub fn any() -> Shape {
        Shape(None)
    }

    /// Rank `rank`, any sizes.
    pub fn rank(rank: usize) -> Shape {
        Shape(Some((0..rank).map(|_| Dim::any("?")).collect()))
    }

    /// Exactly these sizes.
    pub fn exact(sizes: &[usize]) -> Shape {
        Shape(Some(sizes.iter().map(|&n| Dim::fixed(n)).collect()))
    }

    /// These dimensions.
    pub fn new(dims: Vec<Dim>) -> Shape {
        Shape(Some(dims))
    }

    /// Parses a pattern such as `"[N, 3]"` or `"[7·J=140, N + I]"` (brackets optional).
    pub fn parse(pattern: &str) -> Shape {
        let inner = pattern.trim().trim_start_matches('[').trim_end_matches(']').trim();
        if inner.is_empty() {
            return Shape(Some(Vec::new()));
        }
        Shape(Some(inner.split(',').map(Dim::parse).collect()))
    }

    /// The dimensions, `None` for any shape.
    pub fn dims(&self) -> Option<&[Dim]> {
        self.0.as_deref()
    }

    /// Whether `shape` fits.
    pub fn matches(&self, shape: &[usize]) -> bool {
        match &self.0 {
            None => true,
            Some(dims) => dims.len() == shape.len() && dims.iter().zip(shape).all(|(d, &n)| d.matches(n)),
        }
    }
}

impl fmt::Display for Shape {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let Some(dims) = &self.0 else {
            return f.write_str("(any)");
        };
        f.write_str("[")?;
        for (i, d) in dims.iter().enumerate() {
            if i > 0 {
                f.write_str(", ")?;
            }
            write!(f, "{d}")?;
        }
        f.write_str("]")
    }
}

impl From<&str> for Shape {
    fn from(pattern: &str) -> Shape {
        Shape::parse(pattern)
    }
}

impl From<String> for Shape {
    fn from(pattern: String) -> Shape {
        Shape::parse(&pattern)
    }
}

impl From<&String> for Shape {
    fn from(pattern: &String) -> Shape {
        Shape::parse(pattern)
    }
}

impl From<&[usize]> for Shape {
    fn from(sizes: &[usize]) -> Shape {
        Shape::exact(sizes)
    }
}

impl<const N: usize> From<[usize; N]> for Shape {
    fn from(sizes: [usize; N]) -> Shape {
        Shape::exact(&sizes)
    }
}

impl<const N: usize> From<&[usize; N]> for Shape {
    fn from(sizes: &[usize; N]) -> Shape {
        Shape::exact(sizes)
    }
}

impl From<Vec<usize>> for Shape {
    fn from(sizes: Vec<usize>) -> Shape {
        Shape::exact(&sizes)
    }
}

impl From<&Vec<usize>> for Shape {
    fn from(sizes: &Vec<usize>) -> Shape {
        Shape::exact(sizes)
    }
}

impl From<Vec<Dim>> for Shape {
    fn from(dims: Vec<Dim>) -> Shape {
        Shape::new(dims)
    }
}

impl From<&Shape> for Shape {
    fn from(shape: &Shape) -> Shape {
        shape.clone()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn patterns_parse_match_and_print() {
        let s = Shape::parse("[N, 3]");
        assert!(s.matches(&[7, 3]) && !s.matches(&[7, 4]) && !s.matches(&[3]));
        assert_eq!(s.to_string(), "[N, 3]");
        let s = Shape::from("[7·J=140, N + I]");
        assert!(s.matches(&[140, 9]) && !s.matches(&[139, 9]));
        assert_eq!(s.to_string(), "[7·J=140, N + I]");
        assert_eq!(Shape::from([64, 48]).to_string(), "[64, 48]");
        assert!(Shape::parse("[]").matches(&[]) && !Shape::parse("[]").matches(&[1]));
        assert!(Shape::any().matches(&[1, 2, 3]));
        assert_eq!(Shape::any().to_string(), "(any)");
        assert_eq!(Shape::rank(2).to_string(), "[?, ?]");
        assert_eq!(Shape::new(vec![Dim::is("J", 20), Dim::fixed(8)]).to_string(), "[J=20, 8]");
    }
}
