//! Rules resolved against an environment and evaluated two ways: on whole batches of states as
//! libtorch tensor ops (the training path: a handful of elementwise ops per tree node, no loop over
//! states), and one state at a time by a plain interpreter (acting in an environment; the reference
//! the batched form is tested against). Both compute in f32 with the same operation order.

use std::ops::{Add, Div, Mul, Sub};

use tch::{Kind, Tensor};

use super::syntax::{BinOp, Expr, Leaf, Let, Node, Pos, Tree};
use crate::error::suggestions;

/// A resolution mistake: an unknown name, a type error, an action outside the space.
#[derive(Debug, Clone)]
pub struct ResolveError {
    pub pos: Pos,
    pub message: String,
}

/// What the rules may prescribe.
#[derive(Debug, Clone, PartialEq)]
pub enum ActionSpec {
    /// Discrete actions, by name; a leaf names one or gives its index.
    Discrete(Vec<String>),
    /// A continuous action with these dimension names; a leaf gives one expression per dimension.
    Continuous(Vec<String>),
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Type {
    Number,
    Truth,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Func {
    Abs,
    Sqrt,
    Min,
    Max,
    Clip,
}

const FUNCTIONS: [(&str, Func, usize); 5] =
    [("abs", Func::Abs, 1), ("sqrt", Func::Sqrt, 1), ("min", Func::Min, 2), ("max", Func::Max, 2), ("clip", Func::Clip, 3)];

#[derive(Debug, Clone)]
enum Op {
    Const(f32),
    Feature(usize),
    Binding(usize),
    Neg(Box<Op>),
    Not(Box<Op>),
    Binary(BinOp, Box<Op>, Box<Op>),
    Call(Func, Vec<Op>),
}

#[derive(Debug, Clone)]
enum Decision {
    If { cond: Op, then: Box<Decision>, otherwise: Box<Decision> },
    Abstain,
    Discrete(i64),
    Continuous(Vec<Op>),
}

/// A batch of prescriptions: which states some rule covers, and the action it prescribes there.
pub struct Prescription {
    /// bool [B]
    pub covered: Tensor,
    /// Discrete: i64 [B], −1 where uncovered. Continuous: f32 [B, dims], 0 where uncovered.
    pub actions: Tensor,
}

/// One state's prescription from the interpreter.
#[derive(Debug, Clone, PartialEq)]
pub enum Prescribed {
    Discrete(i64),
    Continuous(Vec<f32>),
}

/// A rule tree (or a lone predicate) resolved against feature and action names.
#[derive(Debug, Clone)]
pub struct Program {
    bindings: Vec<Op>,
    decision: Decision,
    pub action: ActionSpec,
    pub features_used: Vec<usize>,
    pub leaves: usize,
    pub abstaining_leaves: usize,
}

/// A boolean expression over features (an omission predicate).
#[derive(Debug, Clone)]
pub struct Predicate {
    op: Op,
    pub features_used: Vec<usize>,
}

struct Scope<'a> {
    features: &'a [String],
    /// (name, binding index, type), innermost last.
    bindings: Vec<(String, usize, Type)>,
    compiled: Vec<Op>,
    used: std::collections::BTreeSet<usize>,
}

impl Program {
    pub fn resolve(tree: &Tree, features: &[String], action: &ActionSpec) -> Result<Program, ResolveError> {
        let mut scope = Scope { features, bindings: Vec::new(), compiled: Vec::new(), used: Default::default() };
        let mut counts = (0, 0);
        let depth = scope.bind(&tree.lets)?;
        let decision = scope.decision(&tree.root, action, &mut counts)?;
        scope.bindings.truncate(scope.bindings.len() - depth);
        Ok(Program {
            bindings: scope.compiled,
            decision,
            action: action.clone(),
            features_used: scope.used.into_iter().collect(),
            leaves: counts.0,
            abstaining_leaves: counts.1,
        })
    }

    /// Batched evaluation over f32 states [B, features].
    pub fn evaluate(&self, states: &Tensor) -> Prescription {
        let batch = states.size()[0];
        let mut bindings: Vec<Option<Tensor>> = (0..self.bindings.len()).map(|_| None).collect();
        let everyone = Tensor::ones([batch], (Kind::Bool, states.device()));
        let mut out = match &self.action {
            ActionSpec::Discrete(_) => Prescription {
                covered: Tensor::zeros([batch], (Kind::Bool, states.device())),
                actions: Tensor::full([batch], -1, (Kind::Int64, states.device())),
            },
            ActionSpec::Continuous(dims) => Prescription {
                covered: Tensor::zeros([batch], (Kind::Bool, states.device())),
                actions: Tensor::zeros([batch, dims.len() as i64], (Kind::Float, states.device())),
            },
        };
        self.walk(&self.decision, &everyone, states, &mut bindings, &mut out);
        out
    }

    fn walk(&self, node: &Decision, reach: &Tensor, states: &Tensor, bindings: &mut [Option<Tensor>], out: &mut Prescription) {
        match node {
            Decision::If { cond, then, otherwise } => {
                let holds = self.tensor(cond, states, bindings);
                self.walk(then, &reach.logical_and(&holds), states, bindings, out);
                self.walk(otherwise, &reach.logical_and(&holds.logical_not()), states, bindings, out);
            }
            Decision::Abstain => {}
            Decision::Discrete(action) => {
                out.actions = Tensor::from(*action).where_self(reach, &out.actions);
                out.covered = out.covered.logical_or(reach);
            }
            Decision::Continuous(values) => {
                let columns: Vec<Tensor> = values.iter().map(|v| self.tensor(v, states, bindings).expand([states.size()[0]], false)).collect();
                let prescribed = Tensor::stack(&columns, 1);
                out.actions = prescribed.where_self(&reach.unsqueeze(1), &out.actions);
                out.covered = out.covered.logical_or(reach);
            }
        }
    }

    fn tensor(&self, op: &Op, states: &Tensor, cache: &mut [Option<Tensor>]) -> Tensor {
        evaluate(op, states, &self.bindings, cache)
    }

    /// The per-state interpreter: `None` where no rule covers the state.
    pub fn interpret(&self, state: &[f32]) -> Option<Prescribed> {
        let mut bindings = vec![None; self.bindings.len()];
        let mut node = &self.decision;
        loop {
            match node {
                Decision::If { cond, then, otherwise } => {
                    node = if self.scalar(cond, state, &mut bindings) != 0.0 { then } else { otherwise };
                }
                Decision::Abstain => return None,
                Decision::Discrete(action) => return Some(Prescribed::Discrete(*action)),
                Decision::Continuous(values) => {
                    return Some(Prescribed::Continuous(values.iter().map(|v| self.scalar(v, state, &mut bindings)).collect()));
                }
            }
        }
    }

    fn scalar(&self, op: &Op, state: &[f32], cache: &mut [Option<f32>]) -> f32 {
        evaluate(op, state, &self.bindings, cache)
    }
}

impl Predicate {
    pub fn resolve(expr: &Expr, features: &[String]) -> Result<Predicate, ResolveError> {
        let mut scope = Scope { features, bindings: Vec::new(), compiled: Vec::new(), used: Default::default() };
        let op = scope.expect(expr, Type::Truth)?;
        Ok(Predicate { op, features_used: scope.used.into_iter().collect() })
    }

    /// bool [B] over f32 states [B, features].
    pub fn evaluate(&self, states: &Tensor) -> Tensor {
        evaluate::<Tensor>(&self.op, states, &[], &mut []).expand([states.size()[0]], false)
    }

    pub fn holds(&self, state: &[f32]) -> bool {
        evaluate::<f32>(&self.op, state, &[], &mut []) != 0.0
    }
}

/// What an expression evaluates to: a batch column of f32 (`Tensor`, the training path) or one
/// state's f32 (the interpreter). The tree walk below is written once; every primitive is the
/// value type's own, and the tests hold the two to the same results.
trait Value: Sized + Add<Output = Self> + Sub<Output = Self> + Mul<Output = Self> + Div<Output = Self> {
    type States: ?Sized;
    fn constant(value: f32) -> Self;
    fn feature(states: &Self::States, index: usize) -> Self;
    /// Another handle on a computed binding (a cheap copy).
    fn share(&self) -> Self;
    fn negate(self) -> Self;
    fn not(self) -> Self;
    /// A comparison or a logical operator: a truth value (arithmetic is the operators above).
    fn truth_of(op: BinOp, a: Self, b: Self) -> Self;
    fn call(func: Func, args: &[Self]) -> Self;
}

impl Value for Tensor {
    type States = Tensor;

    fn constant(value: f32) -> Tensor {
        Tensor::from(value)
    }

    fn feature(states: &Tensor, index: usize) -> Tensor {
        states.select(1, index as i64)
    }

    fn share(&self) -> Tensor {
        self.shallow_clone()
    }

    fn negate(self) -> Tensor {
        self.neg()
    }

    fn not(self) -> Tensor {
        self.logical_not()
    }

    fn truth_of(op: BinOp, a: Tensor, b: Tensor) -> Tensor {
        match op {
            BinOp::Add | BinOp::Sub | BinOp::Mul | BinOp::Div => unreachable!("arithmetic is evaluated as operators"),
            BinOp::Lt => a.lt_tensor(&b),
            BinOp::Le => a.le_tensor(&b),
            BinOp::Gt => a.gt_tensor(&b),
            BinOp::Ge => a.ge_tensor(&b),
            BinOp::Eq => a.eq_tensor(&b),
            BinOp::Ne => a.ne_tensor(&b),
            BinOp::And => a.logical_and(&b),
            BinOp::Or => a.logical_or(&b),
        }
    }

    fn call(func: Func, args: &[Tensor]) -> Tensor {
        match func {
            Func::Abs => args[0].abs(),
            Func::Sqrt => args[0].sqrt(),
            Func::Min => args[0].minimum(&args[1]),
            Func::Max => args[0].maximum(&args[1]),
            Func::Clip => args[0].maximum(&args[1]).minimum(&args[2]),
        }
    }
}

/// One state's value, in the same f32 operation order as the tensor ops; truth is 1 or 0.
impl Value for f32 {
    type States = [f32];

    fn constant(value: f32) -> f32 {
        value
    }

    fn feature(state: &[f32], index: usize) -> f32 {
        state[index]
    }

    fn share(&self) -> f32 {
        *self
    }

    fn negate(self) -> f32 {
        -self
    }

    fn not(self) -> f32 {
        truth(self == 0.0)
    }

    fn truth_of(op: BinOp, a: f32, b: f32) -> f32 {
        match op {
            BinOp::Add | BinOp::Sub | BinOp::Mul | BinOp::Div => unreachable!("arithmetic is evaluated as operators"),
            BinOp::Lt => truth(a < b),
            BinOp::Le => truth(a <= b),
            BinOp::Gt => truth(a > b),
            BinOp::Ge => truth(a >= b),
            BinOp::Eq => truth(a == b),
            BinOp::Ne => truth(a != b),
            BinOp::And => truth(a != 0.0 && b != 0.0),
            BinOp::Or => truth(a != 0.0 || b != 0.0),
        }
    }

    fn call(func: Func, args: &[f32]) -> f32 {
        // NaN-propagating, as torch.minimum / maximum are.
        let min = |a: f32, b: f32| if a.is_nan() || b.is_nan() { f32::NAN } else { a.min(b) };
        let max = |a: f32, b: f32| if a.is_nan() || b.is_nan() { f32::NAN } else { a.max(b) };
        match func {
            Func::Abs => args[0].abs(),
            Func::Sqrt => args[0].sqrt(),
            Func::Min => min(args[0], args[1]),
            Func::Max => max(args[0], args[1]),
            Func::Clip => min(max(args[0], args[1]), args[2]),
        }
    }
}

fn truth(holds: bool) -> f32 {
    if holds { 1.0 } else { 0.0 }
}

/// One expression over `states` (a batch, or one state). Bindings are computed once, on first use.
fn evaluate<V: Value>(op: &Op, states: &V::States, bindings: &[Op], cache: &mut [Option<V>]) -> V {
    let eval = |op: &Op, cache: &mut [Option<V>]| evaluate(op, states, bindings, cache);
    match op {
        Op::Const(value) => V::constant(*value),
        Op::Feature(index) => V::feature(states, *index),
        Op::Binding(index) => {
            if cache[*index].is_none() {
                cache[*index] = Some(eval(&bindings[*index], cache));
            }
            cache[*index].as_ref().expect("computed above").share()
        }
        Op::Neg(inner) => eval(inner, cache).negate(),
        Op::Not(inner) => eval(inner, cache).not(),
        Op::Binary(op, left, right) => {
            let (a, b) = (eval(left, cache), eval(right, cache));
            match op {
                BinOp::Add => a + b,
                BinOp::Sub => a - b,
                BinOp::Mul => a * b,
                BinOp::Div => a / b,
                _ => V::truth_of(*op, a, b),
            }
        }
        Op::Call(func, args) => {
            let args: Vec<V> = args.iter().map(|a| eval(a, cache)).collect();
            V::call(*func, &args)
        }
    }
}

impl Scope<'_> {
    fn bind(&mut self, lets: &[Let]) -> Result<usize, ResolveError> {
        for binding in lets {
            if self.features.contains(&binding.name) {
                return Err(ResolveError { pos: binding.pos, message: format!("'{}' is a feature name; choose another name for the binding", binding.name) });
            }
            if self.bindings.iter().any(|(name, _, _)| name == &binding.name) {
                return Err(ResolveError { pos: binding.pos, message: format!("'{}' is already bound", binding.name) });
            }
            // A binding holds a number or a condition; its uses are type-checked like any other.
            let (op, kind) = self.expr(&binding.value)?;
            self.compiled.push(op);
            self.bindings.push((binding.name.clone(), self.compiled.len() - 1, kind));
        }
        Ok(lets.len())
    }

    fn decision(&mut self, node: &Node, action: &ActionSpec, counts: &mut (usize, usize)) -> Result<Decision, ResolveError> {
        match node {
            Node::If { cond, then, otherwise, .. } => {
                let cond = self.expect(cond, Type::Truth)?;
                let then = Box::new(self.decision(then, action, counts)?);
                let otherwise = match otherwise {
                    Some(node) => Box::new(self.decision(node, action, counts)?),
                    None => {
                        counts.0 += 1;
                        counts.1 += 1;
                        Box::new(Decision::Abstain)
                    }
                };
                Ok(Decision::If { cond, then, otherwise })
            }
            Node::Block { lets, body } => {
                let depth = self.bind(lets)?;
                let decision = self.decision(body, action, counts);
                self.bindings.truncate(self.bindings.len() - depth);
                decision
            }
            Node::Leaf(leaf, pos) => {
                counts.0 += 1;
                self.leaf(leaf, *pos, action, counts)
            }
        }
    }

    fn leaf(&mut self, leaf: &Leaf, pos: Pos, action: &ActionSpec, counts: &mut (usize, usize)) -> Result<Decision, ResolveError> {
        let fail = |message: String| Err(ResolveError { pos, message });
        match (leaf, action) {
            (Leaf::Abstain, _) => {
                counts.1 += 1;
                Ok(Decision::Abstain)
            }
            (Leaf::Named(name), ActionSpec::Discrete(names)) => match names.iter().position(|n| n == name) {
                Some(index) => Ok(Decision::Discrete(index as i64)),
                None => fail(format!("unknown action '{name}'{} (actions: {})", did_you_mean(name, names), numbered(names))),
            },
            (Leaf::Index(value), ActionSpec::Discrete(names)) => {
                if value.fract() != 0.0 || *value < 0.0 || *value >= names.len() as f64 {
                    return fail(format!("action {value} is outside the action space: {} actions ({})", names.len(), numbered(names)));
                }
                Ok(Decision::Discrete(*value as i64))
            }
            (Leaf::Vector(_), ActionSpec::Discrete(names)) => {
                fail(format!("a [values] leaf is for continuous actions; this environment's actions are discrete ({})", numbered(names)))
            }
            (Leaf::Vector(values), ActionSpec::Continuous(dims)) => {
                if values.len() != dims.len() {
                    return fail(format!("expected {} value(s), one per action dimension ({}), found {}", dims.len(), dims.join(", "), values.len()));
                }
                Ok(Decision::Continuous(values.iter().map(|v| self.expect(v, Type::Number)).collect::<Result<_, _>>()?))
            }
            (Leaf::Named(_) | Leaf::Index(_), ActionSpec::Continuous(dims)) => {
                fail(format!("this environment's action is continuous: write one value per dimension, e.g. [{}]", dims.join(", ")))
            }
        }
    }

    fn expect(&mut self, expr: &Expr, want: Type) -> Result<Op, ResolveError> {
        let (op, got) = self.expr(expr)?;
        if got != want {
            let message = match want {
                Type::Truth => "expected a condition (a comparison, 'and', 'or' or 'not'), found a number",
                Type::Number => "expected a number, found a condition",
            };
            return Err(ResolveError { pos: expr.pos(), message: message.to_string() });
        }
        Ok(op)
    }

    fn expr(&mut self, expr: &Expr) -> Result<(Op, Type), ResolveError> {
        Ok(match expr {
            Expr::Num(value, _) => (Op::Const(*value as f32), Type::Number),
            Expr::Name(name, pos) => {
                if let Some((_, index, kind)) = self.bindings.iter().rev().find(|(n, _, _)| n == name) {
                    (Op::Binding(*index), *kind)
                } else if let Some(index) = self.features.iter().position(|f| f == name) {
                    self.used.insert(index);
                    (Op::Feature(index), Type::Number)
                } else {
                    let mut known: Vec<&str> = self.features.iter().map(String::as_str).collect();
                    known.extend(self.bindings.iter().map(|(n, _, _)| n.as_str()));
                    let listing = if self.features.len() > 12 {
                        format!("{} features, e.g. {}", self.features.len(), self.features[..6].join(", "))
                    } else {
                        self.features.join(", ")
                    };
                    let close = suggestions(name, known.iter().copied());
                    let hint = close.first().map(|c| format!("; did you mean '{c}'?")).unwrap_or_default();
                    return Err(ResolveError { pos: *pos, message: format!("unknown feature or binding '{name}'{hint} (features: {listing})") });
                }
            }
            Expr::Neg(inner, _) => (Op::Neg(Box::new(self.expect(inner, Type::Number)?)), Type::Number),
            Expr::Not(inner, _) => (Op::Not(Box::new(self.expect(inner, Type::Truth)?)), Type::Truth),
            Expr::Binary(op, left, right, _) => {
                let (operands, result) = match op {
                    BinOp::Add | BinOp::Sub | BinOp::Mul | BinOp::Div => (Type::Number, Type::Number),
                    BinOp::Lt | BinOp::Le | BinOp::Gt | BinOp::Ge | BinOp::Eq | BinOp::Ne => (Type::Number, Type::Truth),
                    BinOp::And | BinOp::Or => (Type::Truth, Type::Truth),
                };
                (Op::Binary(*op, Box::new(self.expect(left, operands)?), Box::new(self.expect(right, operands)?)), result)
            }
            Expr::Call(name, args, pos) => {
                let Some((_, func, arity)) = FUNCTIONS.iter().find(|(n, _, _)| n == name) else {
                    let names: Vec<&str> = FUNCTIONS.iter().map(|(n, _, _)| *n).collect();
                    return Err(ResolveError { pos: *pos, message: format!("unknown function '{name}'{} (functions: {})", did_you_mean(name, &names), names.join(", ")) });
                };
                if args.len() != *arity {
                    return Err(ResolveError { pos: *pos, message: format!("{name} takes {arity} argument(s), found {}", args.len()) });
                }
                (Op::Call(*func, args.iter().map(|a| self.expect(a, Type::Number)).collect::<Result<_, _>>()?), Type::Number)
            }
        })
    }
}

fn did_you_mean<S: AsRef<str>>(name: &str, known: &[S]) -> String {
    suggestions(name, known.iter().map(|s| s.as_ref())).first().map(|c| format!("; did you mean '{c}'?")).unwrap_or_default()
}

fn numbered(names: &[String]) -> String {
    names.iter().enumerate().map(|(i, n)| format!("{i} {n}")).collect::<Vec<_>>().join(", ")
}
