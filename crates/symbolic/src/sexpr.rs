//! S-expressions with source positions: the layer below the PDDL parser.

use crate::error::{ParseError, Pos};

/// A parsed s-expression: an atom or a parenthesised list, with where it starts.
#[derive(Debug, Clone, PartialEq)]
pub enum Sexpr {
    /// A symbol, lower-cased (PDDL is case-insensitive).
    Atom(String, Pos),
    /// `( ... )`.
    List(Vec<Sexpr>, Pos),
}

impl Sexpr {
    /// Where this expression starts.
    pub fn pos(&self) -> Pos {
        match self {
            Sexpr::Atom(_, p) | Sexpr::List(_, p) => *p,
        }
    }

    /// The symbol, if an atom.
    pub fn atom(&self) -> Option<&str> {
        match self {
            Sexpr::Atom(s, _) => Some(s),
            Sexpr::List(..) => None,
        }
    }

    /// The items, if a list.
    pub fn list(&self) -> Option<&[Sexpr]> {
        match self {
            Sexpr::List(items, _) => Some(items),
            Sexpr::Atom(..) => None,
        }
    }

    /// Short description for error messages.
    pub fn describe(&self) -> String {
        match self {
            Sexpr::Atom(s, _) => format!("`{s}`"),
            Sexpr::List(items, _) => match items.first().and_then(|i| i.atom()) {
                Some(head) => format!("a list starting with `{head}`"),
                None => "a list".to_string(),
            },
        }
    }
}

/// Reads all top-level expressions of `text`; `file` is named in errors.
pub fn parse_all(text: &str, file: &str) -> Result<Vec<Sexpr>, ParseError> {
    let mut stack: Vec<(Vec<Sexpr>, Pos)> = Vec::new();
    let mut top = Vec::new();
    let (mut line, mut col) = (1usize, 1usize);
    let mut chars = text.chars().peekable();
    let mut atom = String::new();
    let mut atom_pos = Pos { line, col };

    fn flush(atom: &mut String, pos: Pos, stack: &mut [(Vec<Sexpr>, Pos)], top: &mut Vec<Sexpr>) {
        if atom.is_empty() {
            return;
        }
        let a = Sexpr::Atom(atom.to_lowercase(), pos);
        atom.clear();
        match stack.last_mut() {
            Some((items, _)) => items.push(a),
            None => top.push(a),
        }
    }

    while let Some(c) = chars.next() {
        let here = Pos { line, col };
        match c {
            ';' => {
                flush(&mut atom, atom_pos, &mut stack, &mut top);
                // Comment to end of line.
                while let Some(&n) = chars.peek() {
                    if n == '\n' {
                        break;
                    }
                    chars.next();
                    col += 1;
                }
            }
            '(' => {
                flush(&mut atom, atom_pos, &mut stack, &mut top);
                stack.push((Vec::new(), here));
            }
            ')' => {
                flush(&mut atom, atom_pos, &mut stack, &mut top);
                let Some((items, start)) = stack.pop() else {
                    return Err(ParseError::new(file, here, "an unmatched `)`"));
                };
                let list = Sexpr::List(items, start);
                match stack.last_mut() {
                    Some((outer, _)) => outer.push(list),
                    None => top.push(list),
                }
            }
            c if c.is_whitespace() => flush(&mut atom, atom_pos, &mut stack, &mut top),
            c => {
                if atom.is_empty() {
                    atom_pos = here;
                }
                atom.push(c);
            }
        }
        if c == '\n' {
            line += 1;
            col = 1;
        } else {
            col += 1;
        }
    }
    flush(&mut atom, atom_pos, &mut stack, &mut top);
    if let Some((_, start)) = stack.last() {
        return Err(ParseError::new(
            file,
            *start,
            "this `(` is never closed (expected a matching `)` before the end of the file)",
        ));
    }
    Ok(top)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn positions_and_case_and_comments() {
        let e = parse_all("; c\n(Define (x ?Y))  ; tail\n", "f").unwrap();
        assert_eq!(e.len(), 1);
        let items = e[0].list().unwrap();
        assert_eq!(
            items[0],
            Sexpr::Atom("define".into(), Pos { line: 2, col: 2 })
        );
        assert_eq!(items[1].list().unwrap()[1].atom(), Some("?y"));
        assert_eq!(e[0].pos(), Pos { line: 2, col: 1 });
    }

    #[test]
    fn unbalanced_parentheses_are_located() {
        let err = parse_all("(a\n  (b c)", "d.pddl").unwrap_err();
        assert_eq!((err.pos.line, err.pos.col), (1, 1));
        let err = parse_all("(a))", "d.pddl").unwrap_err();
        assert_eq!((err.pos.line, err.pos.col), (1, 4));
        assert!(err.to_string().starts_with("d.pddl:1:4:"), "{err}");
    }
}
