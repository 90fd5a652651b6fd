//! The STRIPS subset of PDDL: `:strips`, `:typing`, `:negative-preconditions`, constants
//! and objects, plus the `:run-condition` key of actions (defaults to the precondition).

use crate::error::{ParseError, Pos, SymbolicError};
use crate::sexpr::{Sexpr, parse_all};

/// Requirements this parser supports.
pub const SUPPORTED_REQUIREMENTS: [&str; 3] = [":strips", ":typing", ":negative-preconditions"];

/// The root type of PDDL.
pub const ROOT_TYPE: &str = "object";

/// `(pred arg ...)`: arguments are variables (`?x`) in schemas, object names when ground.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub struct Atom {
    /// Predicate name.
    pub predicate: String,
    /// Arguments.
    pub args: Vec<String>,
    /// Where it was written.
    pub pos: Pos,
}

impl std::fmt::Display for Atom {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "({}", self.predicate)?;
        for a in &self.args {
            write!(f, " {a}")?;
        }
        write!(f, ")")
    }
}

/// An atom or its negation.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub struct Literal {
    /// The atom.
    pub atom: Atom,
    /// False for `(not atom)`.
    pub positive: bool,
}

/// `?x - type` or `name - type`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Typed {
    /// Variable or object name.
    pub name: String,
    /// Its type.
    pub ty: String,
    /// Where it was written.
    pub pos: Pos,
}

/// A predicate declaration.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PredicateDecl {
    /// Name.
    pub name: String,
    /// Typed parameters.
    pub params: Vec<Typed>,
}

/// An action schema.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Action {
    /// Name.
    pub name: String,
    /// Typed parameters.
    pub params: Vec<Typed>,
    /// Precondition literals (a conjunction).
    pub precondition: Vec<Literal>,
    /// Add effects.
    pub add: Vec<Atom>,
    /// Delete effects.
    pub delete: Vec<Atom>,
    /// Run condition literals; `None` = the precondition.
    pub run_condition: Option<Vec<Literal>>,
    /// Where the action was written.
    pub pos: Pos,
}

/// A domain file.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Domain {
    /// Name.
    pub name: String,
    /// File it came from (for errors).
    pub file: String,
    /// Declared requirements.
    pub requirements: Vec<String>,
    /// `(type, parent)` pairs in declaration order.
    pub types: Vec<(String, String)>,
    /// Domain constants.
    pub constants: Vec<Typed>,
    /// Predicates in declaration order (this order becomes the ground fact order).
    pub predicates: Vec<PredicateDecl>,
    /// Action schemas in declaration order.
    pub actions: Vec<Action>,
}

/// A problem file (or a task: start state and goal).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Problem {
    /// Name.
    pub name: String,
    /// File it came from (for errors).
    pub file: String,
    /// Objects besides the domain's constants.
    pub objects: Vec<Typed>,
    /// True atoms of the start state (all others are false).
    pub init: Vec<Atom>,
    /// Goal literals (a conjunction).
    pub goal: Vec<Literal>,
}

struct Ctx<'a> {
    file: &'a str,
}

impl Ctx<'_> {
    fn err<T>(&self, pos: Pos, msg: impl Into<String>) -> Result<T, ParseError> {
        Err(ParseError::new(self.file, pos, msg))
    }

    fn list<'s>(&self, e: &'s Sexpr, what: &str) -> Result<&'s [Sexpr], ParseError> {
        match e {
            Sexpr::List(items, _) => Ok(items),
            Sexpr::Atom(..) => {
                self.err(e.pos(), format!("expected {what}, found {}", e.describe()))
            }
        }
    }

    fn atom<'s>(&self, e: &'s Sexpr, what: &str) -> Result<&'s str, ParseError> {
        match e {
            Sexpr::Atom(s, _) => Ok(s),
            Sexpr::List(..) => {
                self.err(e.pos(), format!("expected {what}, found {}", e.describe()))
            }
        }
    }

    /// `(define (KIND name) sections...)` -> name and sections.
    fn define<'s>(
        &self,
        top: &'s [Sexpr],
        kind: &str,
        end: Pos,
    ) -> Result<(String, &'s [Sexpr]), ParseError> {
        let Some(first) = top.first() else {
            return self.err(
                end,
                format!("expected `(define ({kind} NAME) ...)`, found an empty file"),
            );
        };
        if let Some(extra) = top.get(1) {
            return self.err(
                extra.pos(),
                "expected the end of the file after the `define` form",
            );
        }
        let items = self.list(first, &format!("`(define ({kind} NAME) ...)`"))?;
        match items.first().and_then(|i| i.atom()) {
            Some("define") => {}
            _ => {
                return self.err(
                    first.pos(),
                    format!("expected `(define ({kind} NAME) ...)`"),
                );
            }
        }
        let Some(head) = items.get(1) else {
            return self.err(
                first.pos(),
                format!("expected `({kind} NAME)` after `define`"),
            );
        };
        let h = self.list(head, &format!("`({kind} NAME)`"))?;
        match (
            h.first().and_then(|i| i.atom()),
            h.get(1).and_then(|i| i.atom()),
            h.len(),
        ) {
            (Some(k), Some(name), 2) if k == kind => Ok((name.to_string(), &items[2..])),
            _ => self.err(
                head.pos(),
                format!("expected `({kind} NAME)`, found {}", head.describe()),
            ),
        }
    }

    /// `a b - t c - u d` -> typed names (untyped ones are `object`).
    fn typed_list(&self, items: &[Sexpr], variables: bool) -> Result<Vec<Typed>, ParseError> {
        let mut out = Vec::new();
        let mut pending: Vec<(String, Pos)> = Vec::new();
        let mut i = 0;
        while i < items.len() {
            let s = self.atom(
                &items[i],
                if variables { "a `?variable`" } else { "a name" },
            )?;
            if s == "-" {
                let Some(ty) = items.get(i + 1) else {
                    return self.err(items[i].pos(), "expected a type name after `-`");
                };
                if ty
                    .list()
                    .is_some_and(|l| l.first().and_then(|h| h.atom()) == Some("either"))
                {
                    return self.err(
                        ty.pos(),
                        "`(either ...)` types are not supported (only :typing with single types)",
                    );
                }
                let ty = self.atom(ty, "a type name")?;
                if pending.is_empty() {
                    return self.err(items[i].pos(), "expected names before `-`");
                }
                for (name, pos) in pending.drain(..) {
                    out.push(Typed {
                        name,
                        ty: ty.to_string(),
                        pos,
                    });
                }
                i += 2;
                continue;
            }
            if variables != s.starts_with('?') {
                let what = if variables {
                    "a `?variable`"
                } else {
                    "a name (not a `?variable`)"
                };
                return self.err(items[i].pos(), format!("expected {what}, found `{s}`"));
            }
            pending.push((s.to_string(), items[i].pos()));
            i += 1;
        }
        for (name, pos) in pending {
            out.push(Typed {
                name,
                ty: ROOT_TYPE.to_string(),
                pos,
            });
        }
        Ok(out)
    }

    fn parse_atom(&self, e: &Sexpr) -> Result<Atom, ParseError> {
        let items = self.list(e, "an atom `(predicate args...)`")?;
        let Some(head) = items.first() else {
            return self.err(
                e.pos(),
                "expected an atom `(predicate args...)`, found `()`",
            );
        };
        let predicate = self.atom(head, "a predicate name")?;
        if matches!(
            predicate,
            "and" | "not" | "or" | "imply" | "forall" | "exists" | "when" | "="
        ) {
            let why = match predicate {
                "and" | "not" => "a nested `and`/`not` here".to_string(),
                "=" => "equality (`=`) is not supported".to_string(),
                other => format!("`{other}` is not STRIPS"),
            };
            return self.err(head.pos(), format!("expected an atom, found {why}"));
        }
        let mut args = Vec::new();
        for a in &items[1..] {
            args.push(
                self.atom(a, "an argument (a name or `?variable`)")?
                    .to_string(),
            );
        }
        Ok(Atom {
            predicate: predicate.to_string(),
            args,
            pos: e.pos(),
        })
    }

    fn parse_literal(&self, e: &Sexpr) -> Result<Literal, ParseError> {
        if let Some(items) = e.list()
            && items.first().and_then(|h| h.atom()) == Some("not")
        {
            if items.len() != 2 {
                return self.err(e.pos(), "expected `(not (predicate args...))`");
            }
            return Ok(Literal {
                atom: self.parse_atom(&items[1])?,
                positive: false,
            });
        }
        Ok(Literal {
            atom: self.parse_atom(e)?,
            positive: true,
        })
    }

    /// A `(:keyword body...)` section: its keyword and body.
    fn section<'s>(&self, s: &'s Sexpr, what: &str) -> Result<(&'s str, &'s [Sexpr]), ParseError> {
        let items = self.list(s, what)?;
        let key = items
            .first()
            .map(|k| self.atom(k, "a section keyword"))
            .transpose()?
            .unwrap_or("");
        Ok((key, items.get(1..).unwrap_or(&[])))
    }

    /// A conjunction of literals: `(and L...)`, `()`, or one literal.
    fn conjunction(&self, e: &Sexpr) -> Result<Vec<Literal>, ParseError> {
        match e.list() {
            Some([]) => Ok(Vec::new()),
            Some(items) if items.first().and_then(|h| h.atom()) == Some("and") => {
                items[1..].iter().map(|i| self.parse_literal(i)).collect()
            }
            _ => Ok(vec![self.parse_literal(e)?]),
        }
    }
}

fn read(path: &std::path::Path) -> Result<String, SymbolicError> {
    std::fs::read_to_string(path).map_err(|source| SymbolicError::Io {
        file: path.display().to_string(),
        source,
    })
}

fn end_pos(text: &str) -> Pos {
    Pos {
        line: text.lines().count().max(1),
        col: 1,
    }
}

impl Domain {
    /// Reads a domain file.
    pub fn load(path: impl AsRef<std::path::Path>) -> Result<Self, SymbolicError> {
        let path = path.as_ref();
        Ok(Self::parse(&read(path)?, &path.display().to_string())?)
    }

    /// Parses domain text; `file` is named in errors.
    pub fn parse(text: &str, file: &str) -> Result<Self, ParseError> {
        let cx = Ctx { file };
        let top = parse_all(text, file)?;
        let (name, sections) = cx.define(&top, "domain", end_pos(text))?;
        let mut d = Domain {
            name,
            file: file.to_string(),
            requirements: vec![":strips".into()],
            types: Vec::new(),
            constants: Vec::new(),
            predicates: Vec::new(),
            actions: Vec::new(),
        };
        for s in sections {
            let (key, body) = cx.section(s, "a section such as `(:predicates ...)`")?;
            match key {
                ":requirements" => {
                    for r in body {
                        let r_name = cx.atom(r, "a requirement such as `:strips`")?;
                        if !SUPPORTED_REQUIREMENTS.contains(&r_name) {
                            return cx.err(
                                r.pos(),
                                format!(
                                    "unsupported requirement `{r_name}` (expected one of {})",
                                    SUPPORTED_REQUIREMENTS.join(", ")
                                ),
                            );
                        }
                        d.requirements.push(r_name.to_string());
                    }
                }
                ":types" => {
                    for t in cx.typed_list(body, false)? {
                        d.types.push((t.name, t.ty));
                    }
                    // A parent that is not declared itself is a child of the root type.
                    let parents: Vec<String> = d.types.iter().map(|(_, p)| p.clone()).collect();
                    for p in parents {
                        if p != ROOT_TYPE && !d.types.iter().any(|(t, _)| *t == p) {
                            d.types.push((p, ROOT_TYPE.to_string()));
                        }
                    }
                }
                ":constants" => d.constants = cx.typed_list(body, false)?,
                ":predicates" => {
                    for p in body {
                        let items = cx.list(p, "a predicate declaration `(name ?x - type ...)`")?;
                        let Some(head) = items.first() else {
                            return cx.err(p.pos(), "expected a predicate declaration, found `()`");
                        };
                        d.predicates.push(PredicateDecl {
                            name: cx.atom(head, "a predicate name")?.to_string(),
                            params: cx.typed_list(&items[1..], true)?,
                        });
                    }
                }
                ":action" => d.actions.push(parse_action(&cx, s.pos(), body)?),
                other => {
                    return cx.err(s.pos(), format!(
                        "unsupported section `{other}` (expected :requirements, :types, :constants, :predicates or :action)"
                    ));
                }
            }
        }
        d.check(&cx)?;
        Ok(d)
    }

    /// The parent of a type (`object` for the root's children).
    pub fn parent_of(&self, ty: &str) -> Option<&str> {
        self.types
            .iter()
            .find(|(t, _)| t == ty)
            .map(|(_, p)| p.as_str())
    }

    /// Whether `ty` is `of` or one of its subtypes.
    pub fn is_subtype(&self, ty: &str, of: &str) -> bool {
        let mut t = ty;
        for _ in 0..=self.types.len() {
            if t == of {
                return true;
            }
            match self.parent_of(t) {
                Some(p) => t = p,
                None => return of == ROOT_TYPE,
            }
        }
        false
    }

    fn known_type(&self, ty: &str) -> bool {
        ty == ROOT_TYPE || self.types.iter().any(|(t, _)| t == ty)
    }

    /// Checks names, arities, variables and types used by the actions.
    fn check(&self, cx: &Ctx) -> Result<(), ParseError> {
        for c in &self.constants {
            if !self.known_type(&c.ty) {
                return cx.err(
                    c.pos,
                    format!("constant `{}` has an undeclared type `{}`", c.name, c.ty),
                );
            }
        }
        for a in &self.actions {
            for p in &a.params {
                if !self.known_type(&p.ty) {
                    return cx.err(
                        p.pos,
                        format!(
                            "parameter `{}` of `{}` has an undeclared type `{}`",
                            p.name, a.name, p.ty
                        ),
                    );
                }
            }
            let atoms = a
                .precondition
                .iter()
                .chain(a.run_condition.iter().flatten())
                .map(|l| (&l.atom, !l.positive))
                .chain(a.add.iter().map(|x| (x, false)))
                .chain(a.delete.iter().map(|x| (x, false)));
            for (atom, negated) in atoms {
                if negated
                    && !self
                        .requirements
                        .iter()
                        .any(|r| r == ":negative-preconditions")
                {
                    return cx.err(
                        atom.pos,
                        "a negative condition needs the `:negative-preconditions` requirement",
                    );
                }
                self.check_atom(cx, atom, Some(a))?;
            }
        }
        Ok(())
    }

    /// Checks an atom's predicate, arity and argument types; `action` scopes variables.
    pub(crate) fn check_atom_in(
        &self,
        file: &str,
        atom: &Atom,
        action: Option<&Action>,
        objects: &[Typed],
    ) -> Result<(), ParseError> {
        let cx = Ctx { file };
        let Some(decl) = self.predicates.iter().find(|p| p.name == atom.predicate) else {
            return cx.err(
                atom.pos,
                format!(
                    "unknown predicate `{}` (not declared in `{}`'s :predicates)",
                    atom.predicate, self.name
                ),
            );
        };
        if decl.params.len() != atom.args.len() {
            return cx.err(
                atom.pos,
                format!(
                    "`{}` takes {} argument(s), found {}",
                    atom.predicate,
                    decl.params.len(),
                    atom.args.len()
                ),
            );
        }
        for (arg, param) in atom.args.iter().zip(&decl.params) {
            let ty = if arg.starts_with('?') {
                let Some(p) = action.and_then(|a| a.params.iter().find(|p| &p.name == arg)) else {
                    return cx.err(
                        atom.pos,
                        format!("unknown variable `{arg}` (not a parameter of the action)"),
                    );
                };
                &p.ty
            } else if let Some(c) = self
                .constants
                .iter()
                .chain(objects)
                .find(|c| &c.name == arg)
            {
                &c.ty
            } else {
                return cx.err(
                    atom.pos,
                    format!("unknown object `{arg}` (not a constant or object)"),
                );
            };
            if !self.is_subtype(ty, &param.ty) {
                return cx.err(
                    atom.pos,
                    format!(
                        "`{arg}` is of type `{ty}`, but `{}` expects `{}` there",
                        atom.predicate, param.ty
                    ),
                );
            }
        }
        Ok(())
    }

    fn check_atom(&self, cx: &Ctx, atom: &Atom, action: Option<&Action>) -> Result<(), ParseError> {
        self.check_atom_in(cx.file, atom, action, &[])
    }
}

fn parse_action(cx: &Ctx, pos: Pos, body: &[Sexpr]) -> Result<Action, ParseError> {
    let Some(name) = body.first() else {
        return cx.err(pos, "expected an action name after `:action`");
    };
    let mut a = Action {
        name: cx.atom(name, "an action name")?.to_string(),
        params: Vec::new(),
        precondition: Vec::new(),
        add: Vec::new(),
        delete: Vec::new(),
        run_condition: None,
        pos,
    };
    let mut i = 1;
    while i < body.len() {
        let key = cx.atom(
            &body[i],
            "`:parameters`, `:precondition`, `:effect` or `:run-condition`",
        )?;
        let Some(value) = body.get(i + 1) else {
            return cx.err(body[i].pos(), format!("expected a value after `{key}`"));
        };
        match key {
            ":parameters" => {
                a.params =
                    cx.typed_list(cx.list(value, "a parameter list `(?x - type ...)`")?, true)?
            }
            ":precondition" => a.precondition = cx.conjunction(value)?,
            ":run-condition" => a.run_condition = Some(cx.conjunction(value)?),
            ":effect" => {
                for l in cx.conjunction(value)? {
                    if l.positive {
                        a.add.push(l.atom);
                    } else {
                        a.delete.push(l.atom);
                    }
                }
            }
            other => {
                return cx.err(body[i].pos(), format!(
                    "unknown action key `{other}` (expected :parameters, :precondition, :effect or :run-condition)"
                ));
            }
        }
        i += 2;
    }
    Ok(a)
}

impl Problem {
    /// Reads a problem file for `domain`.
    pub fn load(path: impl AsRef<std::path::Path>, domain: &Domain) -> Result<Self, SymbolicError> {
        let path = path.as_ref();
        Ok(Self::parse(
            &read(path)?,
            &path.display().to_string(),
            domain,
        )?)
    }

    /// Parses problem text for `domain`; `file` is named in errors.
    pub fn parse(text: &str, file: &str, domain: &Domain) -> Result<Self, ParseError> {
        let cx = Ctx { file };
        let top = parse_all(text, file)?;
        let (name, sections) = cx.define(&top, "problem", end_pos(text))?;
        let mut p = Problem {
            name,
            file: file.to_string(),
            objects: Vec::new(),
            init: Vec::new(),
            goal: Vec::new(),
        };
        let mut has_goal = false;
        for s in sections {
            let (key, body) = cx.section(s, "a section such as `(:init ...)`")?;
            match key {
                ":domain" => {
                    let d = body
                        .first()
                        .map(|b| cx.atom(b, "a domain name"))
                        .transpose()?;
                    if d != Some(domain.name.as_str()) {
                        return cx.err(s.pos(), format!("expected `(:domain {})`", domain.name));
                    }
                }
                ":requirements" => {}
                ":objects" => p.objects = cx.typed_list(body, false)?,
                ":init" => {
                    for a in body {
                        p.init.push(cx.parse_atom(a)?);
                    }
                }
                ":goal" => {
                    let Some(g) = body.first() else {
                        return cx.err(s.pos(), "expected a goal formula after `:goal`");
                    };
                    p.goal = cx.conjunction(g)?;
                    has_goal = true;
                }
                other => {
                    return cx.err(s.pos(), format!(
                        "unsupported section `{other}` (expected :domain, :objects, :init or :goal)"
                    ));
                }
            }
        }
        if !has_goal {
            return cx.err(end_pos(text), "expected a `(:goal ...)` section");
        }
        for o in &p.objects {
            if !domain.known_type(&o.ty) {
                return cx.err(
                    o.pos,
                    format!("object `{}` has an undeclared type `{}`", o.name, o.ty),
                );
            }
        }
        for a in p.init.iter().chain(p.goal.iter().map(|l| &l.atom)) {
            domain.check_atom_in(file, a, None, &p.objects)?;
        }
        Ok(p)
    }

    /// A problem from a start state and a goal given as PDDL text (e.g. from a task file):
    /// `init` is a list of atoms, `goal` a formula. `origin` names where they came from.
    pub fn from_parts(
        domain: &Domain,
        name: &str,
        init: &str,
        goal: &str,
        origin: &str,
    ) -> Result<Self, ParseError> {
        let init_file = format!("{origin} (start)");
        let goal_file = format!("{origin} (goal)");
        let cx = Ctx { file: &init_file };
        let mut p = Problem {
            name: name.to_string(),
            file: origin.to_string(),
            objects: Vec::new(),
            init: Vec::new(),
            goal: Vec::new(),
        };
        for a in parse_all(init, &init_file)? {
            let atom = cx.parse_atom(&a)?;
            domain.check_atom_in(&init_file, &atom, None, &[])?;
            p.init.push(atom);
        }
        let gx = Ctx { file: &goal_file };
        let g = parse_all(goal, &goal_file)?;
        match g.as_slice() {
            [one] => p.goal = gx.conjunction(one)?,
            [] => {
                return gx.err(
                    Pos { line: 1, col: 1 },
                    "expected a goal formula, found nothing",
                );
            }
            [_, extra, ..] => {
                return gx.err(
                    extra.pos(),
                    "expected one goal formula (use `(and ...)` for several)",
                );
            }
        }
        for l in &p.goal {
            domain.check_atom_in(&goal_file, &l.atom, None, &[])?;
        }
        Ok(p)
    }
}

fn typed_text(items: &[Typed]) -> String {
    items
        .iter()
        .map(|t| format!("{} - {}", t.name, t.ty))
        .collect::<Vec<_>>()
        .join(" ")
}

fn literals_text(lits: &[Literal]) -> String {
    let one = |l: &Literal| {
        if l.positive {
            l.atom.to_string()
        } else {
            format!("(not {})", l.atom)
        }
    };
    match lits {
        [l] => one(l),
        _ => format!(
            "(and {})",
            lits.iter().map(one).collect::<Vec<_>>().join(" ")
        ),
    }
}

impl Domain {
    /// The domain as PDDL text. With `run_conditions` false the `:run-condition` keys are
    /// left out, for planners that only know standard PDDL (e.g. Fast Downward).
    pub fn to_pddl(&self, run_conditions: bool) -> String {
        let mut out = format!("(define (domain {})\n", self.name);
        out.push_str(&format!(
            "  (:requirements {})\n",
            self.requirements.join(" ")
        ));
        if !self.types.is_empty() {
            let types: Vec<String> = self
                .types
                .iter()
                .map(|(t, p)| format!("{t} - {p}"))
                .collect();
            out.push_str(&format!("  (:types {})\n", types.join(" ")));
        }
        if !self.constants.is_empty() {
            out.push_str(&format!("  (:constants {})\n", typed_text(&self.constants)));
        }
        out.push_str("  (:predicates");
        for p in &self.predicates {
            let params = typed_text(&p.params);
            out.push_str(&format!(
                "\n    ({}{}{})",
                p.name,
                if params.is_empty() { "" } else { " " },
                params
            ));
        }
        out.push_str(")\n");
        for a in &self.actions {
            out.push_str(&format!(
                "  (:action {}\n    :parameters ({})\n",
                a.name,
                typed_text(&a.params)
            ));
            out.push_str(&format!(
                "    :precondition {}\n",
                literals_text(&a.precondition)
            ));
            let effect: Vec<Literal> = a
                .add
                .iter()
                .map(|x| Literal {
                    atom: x.clone(),
                    positive: true,
                })
                .chain(a.delete.iter().map(|x| Literal {
                    atom: x.clone(),
                    positive: false,
                }))
                .collect();
            out.push_str(&format!("    :effect {}", literals_text(&effect)));
            if run_conditions && let Some(r) = &a.run_condition {
                out.push_str(&format!("\n    :run-condition {}", literals_text(r)));
            }
            out.push_str(")\n");
        }
        out.push_str(")\n");
        out
    }
}

impl Problem {
    /// The problem as PDDL text for `domain`.
    pub fn to_pddl(&self, domain: &Domain) -> String {
        let mut out = format!(
            "(define (problem {})\n  (:domain {})\n",
            self.name, domain.name
        );
        if !self.objects.is_empty() {
            out.push_str(&format!("  (:objects {})\n", typed_text(&self.objects)));
        }
        let init: Vec<String> = self.init.iter().map(|a| a.to_string()).collect();
        out.push_str(&format!("  (:init {})\n", init.join(" ")));
        out.push_str(&format!("  (:goal {}))\n", literals_text(&self.goal)));
        out
    }
}
