//! The WKT1 tokenizer and parser behind [`super::convert`]: text → a tree of
//! `KEYWORD[arg, …]` nodes, with the nesting bounded so that hostile input cannot exhaust
//! the stack.

use serde_json::{json, Value};
/// One WKT1 node: `KEYWORD[arg, …]` (or with parentheses).
#[derive(Debug, Clone, PartialEq)]
pub(super) struct Node {
    /// The keyword, upper-cased (WKT1 keywords are case-insensitive).
    pub(super) kw: String,
    pub(super) args: Vec<Arg>,
}

#[derive(Debug, Clone, PartialEq)]
pub(super) enum Arg {
    Str(String),
    Num(f64),
    /// A bare word such as `EAST` in `AXIS["X",EAST]`.
    Enum(String),
    Node(Node),
}

#[derive(Debug, Clone, PartialEq)]
enum Tok {
    Open(char),
    Close(char),
    Comma,
    Str(String),
    Word(String),
}

/// Nesting deeper than this is not a CRS (COMPD_CS → PROJCS → GEOGCS → DATUM → SPHEROID →
/// AUTHORITY is 6); the limit keeps hostile input from exhausting the stack.
const MAX_DEPTH: usize = 32;

fn tokenize(s: &str) -> Result<Vec<(usize, Tok)>, String> {
    let mut toks = vec![];
    let mut it = s.char_indices().peekable();
    while let Some((i, c)) = it.next() {
        match c {
            c if c.is_whitespace() => {}
            '[' | '(' => toks.push((i, Tok::Open(c))),
            ']' | ')' => toks.push((i, Tok::Close(c))),
            ',' => toks.push((i, Tok::Comma)),
            '"' => {
                // A quote inside a string is written twice (OGC 01-009 §7.2).
                let mut text = String::new();
                loop {
                    match it.next() {
                        Some((_, '"')) => {
                            if matches!(it.peek(), Some((_, '"'))) {
                                it.next();
                                text.push('"');
                            } else {
                                break;
                            }
                        }
                        Some((_, ch)) => text.push(ch),
                        None => return Err(format!("WKT: unterminated string at byte {i}")),
                    }
                }
                toks.push((i, Tok::Str(text)));
            }
            _ => {
                let mut w = String::from(c);
                while let Some(&(_, ch)) = it.peek() {
                    if ch.is_whitespace() || "[](),\"".contains(ch) {
                        break;
                    }
                    w.push(ch);
                    it.next();
                }
                toks.push((i, Tok::Word(w)));
            }
        }
    }
    Ok(toks)
}

pub(super) fn parse(s: &str) -> Result<Node, String> {
    let toks = tokenize(s)?;
    let mut p = Parser {
        toks: &toks,
        pos: 0,
    };
    let node = p.node(0)?;
    if let Some((at, _)) = p.toks.get(p.pos) {
        return Err(format!(
            "WKT: unexpected text after the closing bracket of {} at byte {at}",
            node.kw
        ));
    }
    Ok(node)
}

struct Parser<'a> {
    toks: &'a [(usize, Tok)],
    pos: usize,
}

impl<'a> Parser<'a> {
    fn next(&mut self, what: &str) -> Result<(usize, &'a Tok), String> {
        let (at, t) = self
            .toks
            .get(self.pos)
            .ok_or_else(|| format!("WKT: the text ends where {what} was expected"))?;
        self.pos += 1;
        Ok((*at, t))
    }

    fn peek(&self) -> Option<&'a Tok> {
        self.toks.get(self.pos).map(|(_, t)| t)
    }

    fn node(&mut self, depth: usize) -> Result<Node, String> {
        if depth > MAX_DEPTH {
            return Err(format!("WKT: nested deeper than {MAX_DEPTH} levels"));
        }
        let (at, t) = self.next("a keyword")?;
        let kw = match t {
            Tok::Word(w) if w.chars().all(|c| c.is_ascii_alphanumeric() || c == '_') => {
                w.to_ascii_uppercase()
            }
            _ => return Err(format!("WKT: expected a keyword at byte {at}")),
        };
        let (at, t) = self.next(&format!("'[' after {kw}"))?;
        let open = match t {
            Tok::Open(c) => *c,
            _ => return Err(format!("WKT: expected '[' after {kw} at byte {at}")),
        };
        let close = if open == '[' { ']' } else { ')' };
        let mut args = vec![];
        if let Some(Tok::Close(_)) = self.peek() {
            return self.close(kw, args, close);
        }
        loop {
            args.push(self.arg(&kw, depth)?);
            let (at, t) = self.next(&format!("',' or '{close}' in {kw}"))?;
            match t {
                Tok::Comma => {}
                Tok::Close(_) => {
                    self.pos -= 1;
                    return self.close(kw, args, close);
                }
                _ => {
                    return Err(format!(
                        "WKT: expected ',' or '{close}' in {kw} at byte {at}"
                    ))
                }
            }
        }
    }

    fn close(&mut self, kw: String, args: Vec<Arg>, close: char) -> Result<Node, String> {
        let (at, t) = self.next(&format!("'{close}'"))?;
        match t {
            Tok::Close(c) if *c == close => Ok(Node { kw, args }),
            _ => Err(format!(
                "WKT: {kw} is closed by the wrong bracket at byte {at} (expected '{close}')"
            )),
        }
    }

    fn arg(&mut self, kw: &str, depth: usize) -> Result<Arg, String> {
        let (at, t) = self.next(&format!("a value in {kw}"))?;
        match t {
            Tok::Str(s) => Ok(Arg::Str(s.clone())),
            Tok::Word(w) => {
                if let Some(Tok::Open(_)) = self.peek() {
                    self.pos -= 1;
                    return self.node(depth + 1).map(Arg::Node);
                }
                // A word that starts like a number must be a finite one (so "1e400" or
                // "1.2.3" is an error, not an enum); other words are enums such as EAST.
                let numeric = w.starts_with(|c: char| c.is_ascii_digit() || "+-.".contains(c));
                match w.parse::<f64>() {
                    Ok(v) if v.is_finite() && numeric => Ok(Arg::Num(v)),
                    _ if !numeric && w.chars().all(|c| c.is_ascii_alphanumeric() || c == '_') => {
                        Ok(Arg::Enum(w.clone()))
                    }
                    _ => Err(format!("WKT: {w:?} in {kw} at byte {at} is not a value")),
                }
            }
            _ => Err(format!("WKT: expected a value in {kw} at byte {at}")),
        }
    }
}

impl Node {
    pub(super) fn child<'a>(&'a self, kw: &'a str) -> Option<&'a Node> {
        self.children(kw).next()
    }

    pub(super) fn children<'a>(&'a self, kw: &'a str) -> impl Iterator<Item = &'a Node> + 'a {
        self.nodes().filter(move |n| n.kw == kw)
    }

    pub(super) fn nodes(&self) -> impl Iterator<Item = &Node> {
        self.args.iter().filter_map(|a| match a {
            Arg::Node(n) => Some(n),
            _ => None,
        })
    }

    pub(super) fn require<'a>(&'a self, kw: &'a str) -> Result<&'a Node, String> {
        self.child(kw)
            .ok_or_else(|| format!("{} has no {kw}", self.kw))
    }

    pub(super) fn str_arg(&self, i: usize, what: &str) -> Result<&str, String> {
        match self.args.get(i) {
            Some(Arg::Str(s)) => Ok(s),
            _ => Err(format!("{} has no {what} (a quoted string)", self.kw)),
        }
    }

    pub(super) fn name(&self) -> Result<&str, String> {
        self.str_arg(0, "name")
    }

    pub(super) fn num_arg(&self, i: usize, what: &str) -> Result<f64, String> {
        match self.args.get(i) {
            Some(Arg::Num(v)) => Ok(*v),
            _ => Err(format!("{} has no {what} (a number)", self.kw)),
        }
    }

    /// `AUTHORITY["EPSG","7019"]` → `{"authority":"EPSG","code":7019}`. A malformed
    /// AUTHORITY is ignored: the id only names the object, the other fields define it.
    pub(super) fn id(&self) -> Option<Value> {
        let a = self.child("AUTHORITY")?;
        let auth = a.str_arg(0, "authority").ok()?;
        let code = match a.args.get(1)? {
            Arg::Str(s) => match s.trim().parse::<u64>() {
                Ok(n) => json!(n),
                Err(_) => json!(s),
            },
            Arg::Num(v) if v.fract() == 0.0 && *v >= 0.0 && *v < 1e15 => json!(*v as u64),
            _ => return None,
        };
        Some(json!({"authority": auth, "code": code}))
    }
}
