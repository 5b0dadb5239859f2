//! Function coordinates as role files write them: linear combinations of arm coordinates, such as
//! `d(A) + d(B) + d(C)`, `z(A) - z(B)`, `0.5*th(A) - th(C)` or `s(B,2)` on the paper's arms, and `x(M) - x(S)` or
//! `q(M,1)` on robots from URDF (docs/robots.md). Each becomes one row of the function matrix fT_a over x_a
//! (eq. 1).
//!
//! Grammar: `expr := ['+'|'-'] term (('+'|'-') term)*`, `term := [number ['*']] atom`,
//! `atom := ('d'|'th'|'x'|'y'|'z') '(' ROBOT ')' | ('s'|'q') '(' ROBOT ',' JOINT ')'`, ROBOT an arm name (A, B, …,
//! AA, …) or a URDF robot's name, JOINT 1, 2 or 3. Which variables a robot has depends on its kind
//! ([`fbc_model::Machine::coordinate_index`]).

use fbc_model::{Axis, Machine};

/// Why a coordinate expression cannot be used.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("coordinate \"{text}\": {problem} (at character {at})")]
pub struct CoordinateError {
    pub text: String,
    pub problem: String,
    pub at: usize,
}

struct Parser<'a> {
    text: &'a str,
    bytes: &'a [u8],
    pos: usize,
    machine: &'a Machine,
}

impl Parser<'_> {
    fn fail<T>(&self, problem: impl Into<String>) -> Result<T, CoordinateError> {
        Err(CoordinateError {
            text: self.text.to_string(),
            problem: problem.into(),
            at: self.pos + 1,
        })
    }

    fn skip_space(&mut self) {
        while self.pos < self.bytes.len() && self.bytes[self.pos].is_ascii_whitespace() {
            self.pos += 1;
        }
    }

    fn peek(&mut self) -> Option<u8> {
        self.skip_space();
        self.bytes.get(self.pos).copied()
    }

    fn expect(&mut self, c: u8) -> Result<(), CoordinateError> {
        if self.peek() == Some(c) {
            self.pos += 1;
            Ok(())
        } else {
            self.fail(format!("expected '{}'", c as char))
        }
    }

    fn take_while(&mut self, f: impl Fn(u8) -> bool) -> &str {
        self.skip_space();
        let start = self.pos;
        while self.pos < self.bytes.len() && f(self.bytes[self.pos]) {
            self.pos += 1;
        }
        &self.text[start..self.pos]
    }

    fn number(&mut self) -> Result<Option<f64>, CoordinateError> {
        if !matches!(self.peek(), Some(b'0'..=b'9' | b'.')) {
            return Ok(None);
        }
        let start = self.pos;
        let s = self
            .take_while(|b| b.is_ascii_digit() || b == b'.' || b == b'e' || b == b'E')
            .to_string();
        match s.parse::<f64>() {
            Ok(v) if v.is_finite() => Ok(Some(v)),
            _ => {
                self.pos = start;
                self.fail(format!("\"{s}\" is not a number"))
            }
        }
    }

    fn robot(&mut self) -> Result<usize, CoordinateError> {
        let name = self
            .take_while(|b| b.is_ascii_alphanumeric() || b == b'_')
            .to_string();
        match (self.machine.robot_index(&name), self.machine.arms()) {
            (Some(i), _) => Ok(i),
            (None, Some(_)) => self.fail(format!(
                "no arm \"{name}\" (this robot's arms are {})",
                self.machine.robot_names()
            )),
            (None, None) => self.fail(format!(
                "no robot \"{name}\" (this machine's robots are {})",
                self.machine.robot_names()
            )),
        }
    }

    fn atom(&mut self) -> Result<usize, CoordinateError> {
        let at = self.pos;
        let var = self.take_while(|b| b.is_ascii_lowercase()).to_string();
        let paper = self.machine.arms().is_some();
        let axis = match var.as_str() {
            "d" if paper => Axis::D,
            "th" if paper => Axis::Theta,
            "x" if !paper => Axis::X,
            "y" if !paper => Axis::Y,
            "z" => Axis::Z,
            "s" => Axis::Sum(0),
            "q" if !paper => Axis::Joint(0),
            _ => {
                self.pos = at;
                return self.fail(format!(
                    "unknown variable \"{var}\": use {}",
                    self.machine.coordinate_names()
                ));
            }
        };
        self.expect(b'(')?;
        let robot = self.robot()?;
        let axis = match axis {
            Axis::Sum(_) | Axis::Joint(_) => {
                self.expect(b',')?;
                let j = self.take_while(|b| b.is_ascii_digit()).to_string();
                let k = match j.as_str() {
                    "1" | "2" | "3" => j.parse::<usize>().unwrap_or(1) - 1,
                    _ => {
                        return self.fail(format!("joint \"{j}\" of {var}(X,k) must be 1, 2 or 3"));
                    }
                };
                if let Axis::Sum(_) = axis {
                    Axis::Sum(k)
                } else {
                    Axis::Joint(k)
                }
            }
            other => other,
        };
        self.expect(b')')?;
        match self.machine.coordinate_index(robot, axis) {
            Some(i) => Ok(i),
            None => {
                self.pos = at;
                self.fail(format!(
                    "robot \"{}\" has no such coordinate: its are {}",
                    self.machine.robot_name(robot),
                    self.machine.coordinate_names()
                ))
            }
        }
    }
}

/// Parses `text` into a row over the machine's x_a.
pub fn parse_coordinate(text: &str, machine: &Machine) -> Result<Vec<f64>, CoordinateError> {
    let mut p = Parser {
        text,
        bytes: text.as_bytes(),
        pos: 0,
        machine,
    };
    let mut row = vec![0.0; machine.coordinates()];
    let mut first = true;
    loop {
        let sign = match p.peek() {
            Some(b'+') => {
                p.pos += 1;
                1.0
            }
            Some(b'-') => {
                p.pos += 1;
                -1.0
            }
            None if first => return p.fail("empty expression"),
            None => break,
            Some(_) if first => 1.0,
            Some(c) => return p.fail(format!("expected '+' or '-', found '{}'", c as char)),
        };
        let coefficient = match p.number()? {
            Some(v) => {
                if p.peek() == Some(b'*') {
                    p.pos += 1;
                }
                v
            }
            None => 1.0,
        };
        let index = p.atom()?;
        row[index] += sign * coefficient;
        first = false;
    }
    if row.iter().all(|&c| c == 0.0) {
        p.pos = 0;
        return p.fail("all coefficients cancel");
    }
    Ok(row)
}

#[cfg(test)]
mod tests {
    use super::*;
    use fbc_model::{ArmAxis::*, Robot, arm_coordinate_index as idx};

    fn arms(n: usize) -> Machine {
        Machine::Arms(Robot::paper(n))
    }

    #[test]
    fn parses_paper_modes() {
        let r = parse_coordinate("d(A) + d(B) + d(C)", &arms(3)).unwrap();
        assert_eq!((r[idx(0, D)], r[idx(1, D)], r[idx(2, D)]), (1.0, 1.0, 1.0));
        assert_eq!(r.iter().filter(|&&c| c != 0.0).count(), 3);
        let r = parse_coordinate("z(A)-z(B)", &arms(3)).unwrap();
        assert_eq!((r[idx(0, Z)], r[idx(1, Z)]), (1.0, -1.0));
        let r = parse_coordinate(" -0.5*th(C) + 2 th(A) ", &arms(3)).unwrap();
        assert_eq!((r[idx(2, Theta)], r[idx(0, Theta)]), (-0.5, 2.0));
        let r = parse_coordinate("s(B,3)", &arms(3)).unwrap();
        assert_eq!(r[idx(1, Sum(2))], 1.0);
        let r = parse_coordinate("d(AB)", &arms(30)).unwrap();
        assert_eq!(r[idx(27, D)], 1.0);
    }

    #[test]
    fn refuses_malformed() {
        for (text, needle) in [
            ("", "empty"),
            ("d(D)", "no arm \"D\""),
            ("q(A)", "unknown variable"),
            ("d(A) d(B)", "expected '+' or '-'"),
            ("s(A,4)", "must be 1, 2 or 3"),
            ("d(A", "expected ')'"),
            ("d(A) - d(A)", "cancel"),
            ("1e999*d(A)", "not a number"),
        ] {
            let e = parse_coordinate(text, &arms(3)).unwrap_err();
            assert!(e.to_string().contains(needle), "{text:?}: {e}");
        }
    }
}
