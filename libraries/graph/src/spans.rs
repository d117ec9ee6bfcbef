//! Where each YAML node sits in the file, so semantic errors can name a line and column.
//!
//! serde_yaml reports locations only for errors it finds itself; checks that run after
//! deserialisation (unknown input, type mismatch, duplicate id, bad param) look the offending
//! path up here.
use std::collections::HashMap;
use yaml_rust2::parser::{Event, MarkedEventReceiver, Parser};
use yaml_rust2::scanner::Marker;

/// 1-based line and column.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Pos {
    pub line: usize,
    pub column: usize,
}

/// Path (`nodes[2].inputs.joints`) → position of that key (for mapping entries) or item.
#[derive(Default, Debug)]
pub struct Spans {
    map: HashMap<String, Pos>,
}

impl Spans {
    pub fn parse(text: &str) -> Spans {
        let mut builder = Builder::default();
        let mut parser = Parser::new_from_str(text);
        // A YAML syntax error is reported by serde_yaml with its own location; here we keep
        // whatever was indexed before it.
        let _ = parser.load(&mut builder, false);
        Spans { map: builder.map }
    }

    /// The position of `path`, or of its closest indexed ancestor.
    pub fn find(&self, path: &str) -> Option<Pos> {
        let mut p = path;
        loop {
            if let Some(pos) = self.map.get(p) {
                return Some(*pos);
            }
            let cut = p.rfind(['.', '['])?;
            p = &p[..cut];
        }
    }
}

enum Frame {
    Map { path: String, key: Option<String> },
    Seq { path: String, index: usize },
}

#[derive(Default)]
struct Builder {
    stack: Vec<Frame>,
    map: HashMap<String, Pos>,
}

impl Builder {
    /// The path of the value about to start, given the enclosing container.
    fn child_path(&mut self, mark: Marker) -> Option<String> {
        match self.stack.last_mut() {
            None => Some(String::new()),
            Some(Frame::Map { path, key }) => key.take().map(|k| join(path, &k)),
            Some(Frame::Seq { path, index }) => {
                let p = format!("{path}[{index}]");
                *index += 1;
                self.map.entry(p.clone()).or_insert(pos(mark));
                Some(p)
            }
        }
    }

    fn scalar(&mut self, value: String, mark: Marker) {
        if let Some(Frame::Map { path, key }) = self.stack.last_mut() {
            if key.is_none() {
                self.map.insert(join(path, &value), pos(mark));
                *key = Some(value);
                return;
            }
        }
        if let Some(p) = self.child_path(mark) {
            // Values of mapping entries point at their key (already indexed); keep that.
            self.map.entry(p).or_insert(pos(mark));
        }
    }
}

fn join(path: &str, key: &str) -> String {
    if path.is_empty() {
        key.to_string()
    } else {
        format!("{path}.{key}")
    }
}

fn pos(mark: Marker) -> Pos {
    Pos {
        line: mark.line(),
        column: mark.col() + 1,
    }
}

impl MarkedEventReceiver for Builder {
    fn on_event(&mut self, ev: Event, mark: Marker) {
        match ev {
            Event::Scalar(value, ..) => self.scalar(value.to_string(), mark),
            Event::MappingStart(..) => {
                let path = self.child_path(mark).unwrap_or_default();
                self.stack.push(Frame::Map { path, key: None });
            }
            Event::SequenceStart(..) => {
                let path = self.child_path(mark).unwrap_or_default();
                self.stack.push(Frame::Seq { path, index: 0 });
            }
            Event::MappingEnd | Event::SequenceEnd => {
                self.stack.pop();
            }
            Event::Alias(_) => {
                let _ = self.child_path(mark);
            }
            _ => {}
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn indexes_keys_and_items() {
        let text = "graph: g\nnodes:\n  - id: a\n    inputs:\n      x: b/y\n  - id: b\n";
        let s = Spans::parse(text);
        assert_eq!(s.find("graph").unwrap().line, 1);
        assert_eq!(s.find("nodes[0].id").unwrap().line, 3);
        assert_eq!(s.find("nodes[0].inputs.x").unwrap().line, 5);
        assert_eq!(s.find("nodes[1].id").unwrap().line, 6);
        assert_eq!(s.find("nodes[1].params.missing").unwrap().line, 6);
    }
}
