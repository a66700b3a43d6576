//! The rule language's syntax: tokens with positions, and a recursive-descent parser into an AST
//! whose every node keeps the position it came from, so later checks can point at it.
//!
//! ```text
//! file   := let* node                       # one decision tree, after optional bindings
//! node   := 'if' expr block ('else' (node-if | block))? | leaf
//! block  := '{' let* node '}'
//! leaf   := 'abstain' | ACTION_NAME | INTEGER | '[' expr (',' expr)* ']'
//! let    := 'let' NAME '=' expr
//! expr   := or;  or := and ('or' and)*;  and := not ('and' not)*;  not := 'not' not | cmp
//! cmp    := sum (('<' | '<=' | '>' | '>=' | '==' | '!=') sum)?
//! sum    := prod (('+' | '-') prod)*;  prod := unary (('*' | '/') unary)*
//! unary  := '-' unary | NUMBER | NAME | NAME '(' expr (',' expr)* ')' | '(' expr ')'
//! ```
//! `#` starts a comment. An `if` without `else` abstains when its condition is false.
//!
//! Limits, so that hostile input ends in an error instead of a stack overflow: a text of at most
//! [`MAX_TEXT_BYTES`], nested at most [`MAX_DEPTH`] levels deep, where every operator of a chain
//! (`a + b + c`, `x and y and z`) counts a level, because the tree it builds is that deep and every
//! later pass (checks, compilation, evaluation, drop) walks it recursively. Lexing is linear.

use std::fmt;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Pos {
    pub line: usize,
    pub col: usize,
}

/// A mistake in a rule or predicate text, at a position.
#[derive(Debug, Clone)]
pub struct SyntaxError {
    pub pos: Pos,
    pub message: String,
}

#[derive(Debug, Clone, PartialEq)]
enum Tok {
    Num(f64),
    Name(String),
    Sym(&'static str),
    End,
}

impl fmt::Display for Tok {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Tok::Num(n) => write!(f, "number {n}"),
            Tok::Name(n) => write!(f, "'{n}'"),
            Tok::Sym(s) => write!(f, "'{s}'"),
            Tok::End => write!(f, "end of input"),
        }
    }
}

/// The deepest nesting the parser accepts (see the module header).
pub const MAX_DEPTH: usize = 256;
/// The largest rule or predicate text accepted: far above any hand-written rule file.
pub const MAX_TEXT_BYTES: usize = 1 << 20;

const SYMBOLS: [&str; 17] = ["<=", ">=", "==", "!=", "<", ">", "+", "-", "*", "/", "(", ")", "{", "}", "[", "]", ","];
const KEYWORDS: [&str; 7] = ["if", "else", "let", "and", "or", "not", "abstain"];

fn lex(text: &str) -> Result<Vec<(Tok, Pos)>, SyntaxError> {
    if text.len() > MAX_TEXT_BYTES {
        return Err(SyntaxError {
            pos: Pos { line: 1, col: 1 },
            message: format!("the text is {} bytes, more than the {MAX_TEXT_BYTES} a rule or predicate may have", text.len()),
        });
    }
    let mut tokens = Vec::new();
    for (line_index, line) in text.lines().enumerate() {
        let chars: Vec<char> = line.chars().collect();
        let mut i = 0;
        while i < chars.len() {
            let pos = Pos { line: line_index + 1, col: i + 1 };
            let c = chars[i];
            if c == '#' {
                break;
            } else if c.is_whitespace() {
                i += 1;
            } else if c.is_ascii_digit() || (c == '.' && chars.get(i + 1).is_some_and(|d| d.is_ascii_digit())) {
                let start = i;
                while i < chars.len() && (chars[i].is_ascii_digit() || chars[i] == '.') {
                    i += 1;
                }
                // An exponent: 1e-3, 2.5E+4.
                if i < chars.len() && (chars[i] == 'e' || chars[i] == 'E') {
                    let mut j = i + 1;
                    if j < chars.len() && (chars[j] == '+' || chars[j] == '-') {
                        j += 1;
                    }
                    if j < chars.len() && chars[j].is_ascii_digit() {
                        i = j;
                        while i < chars.len() && chars[i].is_ascii_digit() {
                            i += 1;
                        }
                    }
                }
                // A number glued to letters ("1e", "2x") is a typo, not a number and a name.
                while i < chars.len() && (chars[i].is_ascii_alphanumeric() || chars[i] == '_') {
                    i += 1;
                }
                let literal: String = chars[start..i].iter().collect();
                let value = literal.parse().map_err(|_| SyntaxError { pos, message: format!("'{literal}' is not a number") })?;
                tokens.push((Tok::Num(value), pos));
            } else if c.is_ascii_alphabetic() || c == '_' {
                let start = i;
                while i < chars.len() && (chars[i].is_ascii_alphanumeric() || chars[i] == '_') {
                    i += 1;
                }
                tokens.push((Tok::Name(chars[start..i].iter().collect()), pos));
            } else if let Some(symbol) = SYMBOLS.iter().find(|s| starts_with(&chars[i..], s)) {
                // Symbols are ASCII: their length in bytes is their length in chars.
                i += symbol.len();
                tokens.push((Tok::Sym(symbol), pos));
            } else if c == '=' {
                i += 1;
                tokens.push((Tok::Sym("="), pos));
            } else {
                return Err(SyntaxError { pos, message: format!("unexpected character '{c}'") });
            }
        }
    }
    let end = Pos { line: text.lines().count().max(1), col: text.lines().last().map_or(1, |l| l.chars().count() + 1) };
    tokens.push((Tok::End, end));
    Ok(tokens)
}

fn starts_with(chars: &[char], symbol: &str) -> bool {
    symbol.chars().enumerate().all(|(k, c)| chars.get(k) == Some(&c))
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BinOp {
    Add,
    Sub,
    Mul,
    Div,
    Lt,
    Le,
    Gt,
    Ge,
    Eq,
    Ne,
    And,
    Or,
}

#[derive(Debug, Clone, PartialEq)]
pub enum Expr {
    Num(f64, Pos),
    Name(String, Pos),
    Neg(Box<Expr>, Pos),
    Not(Box<Expr>, Pos),
    Binary(BinOp, Box<Expr>, Box<Expr>, Pos),
    Call(String, Vec<Expr>, Pos),
}

impl Expr {
    /// Where the expression starts (a binary node stores its operator's position; errors about
    /// the whole expression point at its first token).
    pub fn pos(&self) -> Pos {
        match self {
            Expr::Binary(_, left, _, _) => left.pos(),
            Expr::Num(_, p) | Expr::Name(_, p) | Expr::Neg(_, p) | Expr::Not(_, p) | Expr::Call(_, _, p) => *p,
        }
    }
}

#[derive(Debug, Clone, PartialEq)]
pub struct Let {
    pub name: String,
    pub value: Expr,
    pub pos: Pos,
}

#[derive(Debug, Clone, PartialEq)]
pub enum Leaf {
    Abstain,
    /// An action by name (resolved against the environment later).
    Named(String),
    Index(f64),
    /// One expression per action dimension (continuous actions).
    Vector(Vec<Expr>),
}

#[derive(Debug, Clone, PartialEq)]
pub enum Node {
    If { cond: Expr, then: Box<Node>, otherwise: Option<Box<Node>>, pos: Pos },
    Block { lets: Vec<Let>, body: Box<Node> },
    Leaf(Leaf, Pos),
}

/// A whole rule file: bindings, then one tree.
#[derive(Debug, Clone, PartialEq)]
pub struct Tree {
    pub lets: Vec<Let>,
    pub root: Node,
}

struct Parser {
    tokens: Vec<(Tok, Pos)>,
    at: usize,
    /// Levels of the tree being built above the current token (see [`MAX_DEPTH`]).
    depth: usize,
}

pub fn parse_tree(text: &str) -> Result<Tree, SyntaxError> {
    let mut parser = Parser { tokens: lex(text)?, at: 0, depth: 0 };
    let lets = parser.lets()?;
    if parser.peek() == &Tok::End {
        return Err(parser.error("expected a rule ('if …' or a leaf) after the bindings"));
    }
    let root = parser.node()?;
    parser.expect_end()?;
    Ok(Tree { lets, root })
}

/// A single expression (an omission predicate, for example).
pub fn parse_expr(text: &str) -> Result<Expr, SyntaxError> {
    let mut parser = Parser { tokens: lex(text)?, at: 0, depth: 0 };
    let expr = parser.expr()?;
    parser.expect_end()?;
    Ok(expr)
}

impl Parser {
    fn peek(&self) -> &Tok {
        &self.tokens[self.at].0
    }

    fn pos(&self) -> Pos {
        self.tokens[self.at].1
    }

    fn advance(&mut self) -> (Tok, Pos) {
        let token = self.tokens[self.at].clone();
        if self.at + 1 < self.tokens.len() {
            self.at += 1;
        }
        token
    }

    /// One level deeper, or an error at the current token past [`MAX_DEPTH`].
    fn descend(&mut self) -> Result<(), SyntaxError> {
        self.depth += 1;
        if self.depth > MAX_DEPTH {
            return Err(SyntaxError {
                pos: self.pos(),
                message: format!(
                    "nested more than {MAX_DEPTH} levels deep (each parenthesis, 'if', 'not', sign and each operator of a chain counts one); split the rule with 'let' bindings"
                ),
            });
        }
        Ok(())
    }

    /// Runs `parse` one level deeper.
    fn nested<T>(&mut self, parse: impl FnOnce(&mut Self) -> Result<T, SyntaxError>) -> Result<T, SyntaxError> {
        self.descend()?;
        let value = parse(self);
        self.depth -= 1;
        value
    }

    fn error(&self, expected: &str) -> SyntaxError {
        SyntaxError { pos: self.pos(), message: format!("{expected}, found {}", self.peek()) }
    }

    fn is_sym(&self, symbol: &str) -> bool {
        matches!(self.peek(), Tok::Sym(s) if *s == symbol)
    }

    fn is_word(&self, word: &str) -> bool {
        matches!(self.peek(), Tok::Name(n) if n == word)
    }

    fn expect_sym(&mut self, symbol: &str) -> Result<Pos, SyntaxError> {
        if self.is_sym(symbol) { Ok(self.advance().1) } else { Err(self.error(&format!("expected '{symbol}'"))) }
    }

    fn expect_end(&mut self) -> Result<(), SyntaxError> {
        if self.peek() == &Tok::End { Ok(()) } else { Err(self.error("expected the end of the rules")) }
    }

    fn name(&mut self, what: &str) -> Result<(String, Pos), SyntaxError> {
        match self.peek().clone() {
            Tok::Name(name) if !KEYWORDS.contains(&name.as_str()) => {
                let pos = self.advance().1;
                Ok((name, pos))
            }
            _ => Err(self.error(&format!("expected {what}"))),
        }
    }

    fn lets(&mut self) -> Result<Vec<Let>, SyntaxError> {
        let mut lets = Vec::new();
        while self.is_word("let") {
            let pos = self.advance().1;
            let (name, _) = self.name("a name after 'let'")?;
            self.expect_sym("=")?;
            lets.push(Let { name, value: self.expr()?, pos });
        }
        Ok(lets)
    }

    fn node(&mut self) -> Result<Node, SyntaxError> {
        self.nested(Self::node_here)
    }

    fn node_here(&mut self) -> Result<Node, SyntaxError> {
        if self.is_word("if") {
            let pos = self.advance().1;
            let cond = self.expr()?;
            let then = Box::new(self.block()?);
            let otherwise = if self.is_word("else") {
                self.advance();
                Some(Box::new(if self.is_word("if") { self.node()? } else { self.block()? }))
            } else {
                None
            };
            return Ok(Node::If { cond, then, otherwise, pos });
        }
        self.leaf()
    }

    fn block(&mut self) -> Result<Node, SyntaxError> {
        self.expect_sym("{")?;
        let lets = self.lets()?;
        if self.is_sym("}") {
            return Err(self.error("expected a rule or a leaf inside the block (write 'abstain' for none)"));
        }
        let body = Box::new(self.node()?);
        self.expect_sym("}")?;
        Ok(if lets.is_empty() { *body } else { Node::Block { lets, body } })
    }

    fn leaf(&mut self) -> Result<Node, SyntaxError> {
        let pos = self.pos();
        match self.peek().clone() {
            Tok::Name(word) if word == "abstain" => {
                self.advance();
                Ok(Node::Leaf(Leaf::Abstain, pos))
            }
            Tok::Name(word) if !KEYWORDS.contains(&word.as_str()) => {
                self.advance();
                Ok(Node::Leaf(Leaf::Named(word), pos))
            }
            Tok::Num(value) => {
                self.advance();
                Ok(Node::Leaf(Leaf::Index(value), pos))
            }
            Tok::Sym("[") => {
                self.advance();
                let mut values = vec![self.expr()?];
                while self.is_sym(",") {
                    self.advance();
                    values.push(self.expr()?);
                }
                self.expect_sym("]")?;
                Ok(Node::Leaf(Leaf::Vector(values), pos))
            }
            _ => Err(self.error("expected 'if', an action (name, index or [values]) or 'abstain'")),
        }
    }

    fn expr(&mut self) -> Result<Expr, SyntaxError> {
        self.nested(|p| p.chain(Self::and, |tok| matches!(tok, Tok::Name(n) if n == "or").then_some(BinOp::Or)))
    }

    /// A left-associative chain `operand (op operand)*`; each operator is one level deeper.
    fn chain(&mut self, operand: fn(&mut Self) -> Result<Expr, SyntaxError>, operator: fn(&Tok) -> Option<BinOp>) -> Result<Expr, SyntaxError> {
        let outer = self.depth;
        let mut left = operand(self)?;
        let result = loop {
            let Some(op) = operator(self.peek()) else { break Ok(left) };
            let pos = self.advance().1;
            if let Err(error) = self.descend() {
                break Err(error);
            }
            match operand(self) {
                Ok(right) => left = Expr::Binary(op, Box::new(left), Box::new(right), pos),
                Err(error) => break Err(error),
            }
        };
        self.depth = outer;
        result
    }

    fn and(&mut self) -> Result<Expr, SyntaxError> {
        self.chain(Self::not, |tok| matches!(tok, Tok::Name(n) if n == "and").then_some(BinOp::And))
    }

    fn not(&mut self) -> Result<Expr, SyntaxError> {
        if self.is_word("not") {
            let pos = self.advance().1;
            return self.nested(|p| Ok(Expr::Not(Box::new(p.not()?), pos)));
        }
        self.comparison()
    }

    fn comparison(&mut self) -> Result<Expr, SyntaxError> {
        let left = self.sum()?;
        let op = match self.peek() {
            Tok::Sym("<") => BinOp::Lt,
            Tok::Sym("<=") => BinOp::Le,
            Tok::Sym(">") => BinOp::Gt,
            Tok::Sym(">=") => BinOp::Ge,
            Tok::Sym("==") => BinOp::Eq,
            Tok::Sym("!=") => BinOp::Ne,
            Tok::Sym("=") => return Err(self.error("expected a comparison ('==' compares, '=' only binds in 'let')")),
            _ => return Ok(left),
        };
        let pos = self.advance().1;
        let right = self.sum()?;
        if matches!(self.peek(), Tok::Sym("<" | "<=" | ">" | ">=" | "==" | "!=")) {
            return Err(self.error("comparisons do not chain; combine them with 'and'"));
        }
        Ok(Expr::Binary(op, Box::new(left), Box::new(right), pos))
    }

    fn sum(&mut self) -> Result<Expr, SyntaxError> {
        self.chain(Self::product, |tok| match tok {
            Tok::Sym("+") => Some(BinOp::Add),
            Tok::Sym("-") => Some(BinOp::Sub),
            _ => None,
        })
    }

    fn product(&mut self) -> Result<Expr, SyntaxError> {
        self.chain(Self::unary, |tok| match tok {
            Tok::Sym("*") => Some(BinOp::Mul),
            Tok::Sym("/") => Some(BinOp::Div),
            _ => None,
        })
    }

    fn unary(&mut self) -> Result<Expr, SyntaxError> {
        let pos = self.pos();
        match self.peek().clone() {
            Tok::Sym("-") => {
                self.advance();
                self.nested(|p| Ok(Expr::Neg(Box::new(p.unary()?), pos)))
            }
            Tok::Num(value) => {
                self.advance();
                Ok(Expr::Num(value, pos))
            }
            Tok::Sym("(") => {
                self.advance();
                let inner = self.expr()?;
                self.expect_sym(")")?;
                Ok(inner)
            }
            Tok::Name(_) => {
                let (name, pos) = self.name("a feature, a binding or a number")?;
                if !self.is_sym("(") {
                    return Ok(Expr::Name(name, pos));
                }
                self.advance();
                let mut args = vec![self.expr()?];
                while self.is_sym(",") {
                    self.advance();
                    args.push(self.expr()?);
                }
                self.expect_sym(")")?;
                Ok(Expr::Call(name, args, pos))
            }
            _ => Err(self.error("expected a feature, a binding, a number or '('")),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn precedence_and_positions() {
        let expr = parse_expr("a + 2 * b > 1 and not c < 0").unwrap();
        let Expr::Binary(BinOp::And, left, right, pos) = expr else { panic!() };
        assert_eq!(pos, Pos { line: 1, col: 15 });
        assert!(matches!(*left, Expr::Binary(BinOp::Gt, ..)));
        assert!(matches!(*right, Expr::Not(..)));
        let Expr::Binary(BinOp::Gt, sum, _, _) = *left else { panic!() };
        assert!(matches!(*sum, Expr::Binary(BinOp::Add, _, ref product, _) if matches!(**product, Expr::Binary(BinOp::Mul, ..))));
    }

    #[test]
    fn else_if_chains_and_default_abstain() {
        let tree = parse_tree("let t = x * 2\nif t > 1 { right } else if t < -1 { 0 } # comment\n").unwrap();
        assert_eq!(tree.lets.len(), 1);
        let Node::If { otherwise: Some(other), .. } = tree.root else { panic!() };
        assert!(matches!(*other, Node::If { otherwise: None, .. }));
    }

    #[test]
    fn numbers_with_exponents() {
        assert_eq!(parse_expr("1e-3").unwrap(), Expr::Num(1e-3, Pos { line: 1, col: 1 }));
        assert_eq!(parse_expr(".5").unwrap(), Expr::Num(0.5, Pos { line: 1, col: 1 }));
    }

    #[test]
    fn deep_nesting_and_long_chains_are_refused_with_a_position_not_a_stack_overflow() {
        let ok = format!("{}x{}", "(".repeat(MAX_DEPTH - 2), ")".repeat(MAX_DEPTH - 2));
        assert!(parse_expr(&ok).is_ok());
        let expressions = [
            format!("{}x{}", "(".repeat(10_000), ")".repeat(10_000)),
            format!("{}x", "-".repeat(10_000)),
            format!("{}x > 0", "not ".repeat(10_000)),
            format!("x > 0{}", " and x > 0".repeat(20_000)),
            (0..20_000).map(|k| format!("x{k}")).collect::<Vec<_>>().join(" +\n"),
        ];
        let trees = ["if x > 0 { ".repeat(10_000) + "left" + &" }".repeat(10_000), "if x > 0 { left } else ".repeat(10_000) + "{ left }"];
        let errors = expressions.iter().map(|text| parse_expr(text).unwrap_err()).chain(trees.iter().map(|text| parse_tree(text).unwrap_err()));
        for error in errors {
            assert!(error.message.contains("levels deep"), "{}", error.message);
        }
        let long_line = format!("{}x{}", "(".repeat(200), ")".repeat(200)) + &" + 1".repeat(50);
        assert!(parse_expr(&long_line).is_ok());
    }

    #[test]
    fn oversized_texts_are_refused() {
        let error = parse_expr(&"1".repeat(MAX_TEXT_BYTES + 1)).unwrap_err();
        assert!(error.message.contains("more than the"), "{}", error.message);
    }

    #[test]
    fn mistakes_point_at_line_and_column() {
        let cases = [
            ("if x > 1 { left ", 1, 17, "expected '}'"),
            ("if x > 1 {\n  left\n} else {\n}", 4, 1, "expected a rule or a leaf"),
            ("if x = 1 { left }", 1, 6, "'==' compares"),
            ("if 0 < x < 1 { left }", 1, 10, "do not chain"),
            ("if x > $ { left }", 1, 8, "unexpected character '$'"),
            ("let = 3\nleft", 1, 5, "expected a name after 'let'"),
            ("if x > 1 { left } right", 1, 19, "expected the end"),
        ];
        for (text, line, col, message) in cases {
            let error = parse_tree(text).unwrap_err();
            assert_eq!((error.pos.line, error.pos.col), (line, col), "{text:?}: {}", error.message);
            assert!(error.message.contains(message), "{text:?}: {}", error.message);
        }
    }
}
