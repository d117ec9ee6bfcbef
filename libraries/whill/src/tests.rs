use super::*;
use proptest::prelude::*;

fn joystick(forward: i8, sideways: i8) -> Command {
    Command::Joystick {
        host_control: true,
        forward,
        sideways,
    }
}

fn bytes(hex: &str) -> Vec<u8> {
    hex.split_whitespace()
        .map(|b| u8::from_str_radix(b, 16).unwrap())
        .collect()
}

/// The worked frames of devices.md (whillpy's rule), plus the hand-back.
const TABLE: &[(Command, &str)] = &[
    (Command::Power { on: true }, "AF 03 02 01 AF"),
    (Command::Power { on: false }, "AF 03 02 00 AE"),
    (
        Command::Joystick {
            host_control: true,
            forward: 10,
            sideways: 0,
        },
        "AF 05 03 00 0A 00 A3",
    ),
    (Command::STOP, "AF 05 03 00 00 00 A9"),
    (
        Command::Joystick {
            host_control: true,
            forward: -20,
            sideways: 0,
        },
        "AF 05 03 00 EC 00 45",
    ),
    (
        Command::Joystick {
            host_control: true,
            forward: 20,
            sideways: -80,
        },
        "AF 05 03 00 14 B0 0D",
    ),
    (
        Command::Joystick {
            host_control: true,
            forward: 10,
            sideways: -50,
        },
        "AF 05 03 00 0A CE 6D",
    ),
    (Command::RELEASE, "AF 05 03 01 00 00 A8"),
];

#[test]
fn commands_encode_to_the_documented_bytes() {
    for (command, want) in TABLE {
        assert_eq!(command.frame().unwrap(), bytes(want), "{command}");
        assert_eq!(hex(&command.frame().unwrap()), *want);
    }
}

#[test]
fn documented_frames_parse_back_to_their_commands() {
    for (command, frame) in TABLE {
        let parsed = Parser::new().feed(&bytes(frame));
        assert_eq!(parsed.len(), 1, "{frame}: {parsed:?}");
        assert_eq!(Command::decode(parsed[0].payload().unwrap()), Ok(*command));
    }
}

#[test]
fn joystick_outside_the_range_is_refused() {
    assert_eq!(
        joystick(101, 0).frame(),
        Err(EncodeError::OutOfRange {
            axis: "forward",
            value: 101
        })
    );
    assert_eq!(
        joystick(0, -128).frame(),
        Err(EncodeError::OutOfRange {
            axis: "sideways",
            value: -128
        })
    );
    assert!(joystick(100, -100).frame().is_ok());
}

#[test]
fn garbage_before_a_frame_is_one_rejected_run() {
    let mut line = b"hello".to_vec();
    line.extend(joystick(10, 0).frame().unwrap());
    let parsed = Parser::new().feed(&line);
    assert_eq!(
        parsed,
        vec![
            Parsed::Rejected {
                bytes: b"hello".to_vec(),
                reason: Reject::NoSync
            },
            Parsed::Frame {
                bytes: bytes("AF 05 03 00 0A 00 A3")
            },
        ]
    );
}

#[test]
fn a_bad_length_is_rejected_and_the_next_frame_still_parses() {
    let mut line = bytes("AF 40 01");
    line.extend(Command::STOP.frame().unwrap());
    let parsed = Parser::new().feed(&line);
    assert_eq!(
        parsed,
        vec![
            Parsed::Rejected {
                bytes: bytes("AF 40"),
                reason: Reject::BadLength(0x40)
            },
            Parsed::Rejected {
                bytes: bytes("01"),
                reason: Reject::NoSync
            },
            Parsed::Frame {
                bytes: bytes("AF 05 03 00 00 00 A9")
            },
        ]
    );
    // A zero length would never end.
    assert_eq!(
        Parser::new().feed(&bytes("AF 00")),
        vec![Parsed::Rejected {
            bytes: bytes("AF 00"),
            reason: Reject::BadLength(0)
        }]
    );
}

#[test]
fn a_corrupted_checksum_is_rejected() {
    assert_eq!(
        Parser::new().feed(&bytes("AF 05 03 00 0A 00 A4")),
        vec![Parsed::Rejected {
            bytes: bytes("AF 05 03 00 0A 00 A4"),
            reason: Reject::BadChecksum {
                expected: 0xA3,
                got: 0xA4
            }
        }]
    );
}

#[test]
fn a_partial_frame_costs_no_later_frame() {
    // The start of a joystick frame, then a whole one: the parser reads the partial frame
    // plus two bytes of the next as one frame, finds the checksum wrong, and resynchronises
    // on the sync byte inside.
    let mut line = bytes("AF 05 03 00 0A");
    line.extend(joystick(10, 0).frame().unwrap());
    let parsed = Parser::new().feed(&line);
    assert_eq!(parsed.len(), 2, "{parsed:?}");
    assert_eq!(parsed[0].bytes(), bytes("AF 05 03 00 0A"));
    assert!(matches!(
        parsed[0],
        Parsed::Rejected {
            reason: Reject::BadChecksum { .. },
            ..
        }
    ));
    assert_eq!(parsed[1].bytes(), bytes("AF 05 03 00 0A 00 A3"));
}

#[test]
fn the_xor_checksum_can_be_fooled_by_a_partial_frame() {
    // `AF 05 03 00` cut short, then a frame starting `AF 05 03`, checks out as the frame
    // `AF 05 | 03 00 AF 05 | 03`: a joystick (-81, 5). The chair reads its line the same
    // way, which is why the bridge writes every frame whole and never leaves part of one.
    let mut line = bytes("AF 05 03 00");
    line.extend(joystick(10, 0).frame().unwrap());
    let parsed = Parser::new().feed(&line);
    assert_eq!(parsed[0].bytes(), bytes("AF 05 03 00 AF 05 03"));
    assert_eq!(
        Command::decode(parsed[0].payload().unwrap()),
        Ok(Command::Joystick {
            host_control: true,
            forward: -81,
            sideways: 5
        })
    );
}

#[test]
fn a_frame_split_across_reads_parses_once_complete() {
    let mut parser = Parser::new();
    assert!(parser.feed(&bytes("AF 05 03")).is_empty());
    assert!(parser.feed(&bytes("00 0A")).is_empty());
    let parsed = parser.feed(&bytes("00 A3"));
    assert_eq!(parsed.len(), 1);
    assert_eq!(
        Command::decode(parsed[0].payload().unwrap()),
        Ok(joystick(10, 0))
    );
}

#[test]
fn flush_reports_a_frame_cut_short_and_trailing_garbage() {
    let mut parser = Parser::new();
    assert!(parser.feed(&bytes("AF 05 03")).is_empty());
    assert_eq!(
        parser.flush(),
        vec![Parsed::Rejected {
            bytes: bytes("AF 05 03"),
            reason: Reject::Truncated
        }]
    );
    assert!(parser.feed(b"xy").is_empty());
    assert_eq!(
        parser.flush(),
        vec![Parsed::Rejected {
            bytes: b"xy".to_vec(),
            reason: Reject::NoSync
        }]
    );
    assert!(parser.flush().is_empty());
}

#[test]
fn valid_frames_of_other_commands_are_reported_as_such() {
    assert_eq!(
        Command::decode(&[0x04, 1, 2, 3]),
        Err(CommandError::Unsupported(0x04))
    );
    assert!(matches!(
        Command::decode(&[0x03, 0x00, 0x7F, 0x00]),
        Err(CommandError::Malformed { id: 0x03, .. })
    ));
    assert!(matches!(
        Command::decode(&[0x02, 0x07]),
        Err(CommandError::Malformed { id: 0x02, .. })
    ));
}

fn any_command() -> impl Strategy<Value = Command> {
    prop_oneof![
        any::<bool>().prop_map(|on| Command::Power { on }),
        (any::<bool>(), -100i8..=100, -100i8..=100).prop_map(
            |(host_control, forward, sideways)| {
                Command::Joystick {
                    host_control,
                    forward,
                    sideways,
                }
            }
        ),
    ]
}

/// Garbage that holds no sync byte (a sync byte in garbage may start a frame by chance).
fn noise() -> impl Strategy<Value = Vec<u8>> {
    proptest::collection::vec(any::<u8>().prop_filter("no sync", |&b| b != SYNC), 0..20)
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(2000))]

    /// Every byte fed comes out in exactly one frame or rejected run, in order; valid frames
    /// really are valid.
    #[test]
    fn the_parser_accounts_for_every_byte(line in proptest::collection::vec(any::<u8>(), 0..300),
                                          splits in proptest::collection::vec(0usize..300, 0..8)) {
        let mut parser = Parser::new();
        let mut out = Vec::new();
        let mut cuts: Vec<usize> = splits.into_iter().map(|s| s.min(line.len())).collect();
        cuts.push(0);
        cuts.push(line.len());
        cuts.sort_unstable();
        for w in cuts.windows(2) {
            out.extend(parser.feed(&line[w[0]..w[1]]));
        }
        out.extend(parser.flush());
        let seen: Vec<u8> = out.iter().flat_map(|p| p.bytes().to_vec()).collect();
        prop_assert_eq!(seen, line);
        for p in &out {
            if let Parsed::Frame { bytes } = p {
                prop_assert_eq!(bytes[0], SYNC);
                prop_assert_eq!(usize::from(bytes[1]) + 2, bytes.len());
                prop_assert_eq!(checksum(bytes), 0, "XOR over a frame with its checksum is 0");
            }
        }
    }

    /// Frames separated by arbitrary noise all come through, in order.
    #[test]
    fn frames_survive_noise_between_them(items in proptest::collection::vec((noise(), any_command()), 1..20)) {
        let mut line = Vec::new();
        for (garbage, command) in &items {
            line.extend(garbage);
            line.extend(command.frame().unwrap());
        }
        let mut parser = Parser::new();
        let got: Vec<Command> = parser
            .feed(&line)
            .iter()
            .filter_map(|p| p.payload())
            .map(|payload| Command::decode(payload).unwrap())
            .collect();
        let want: Vec<Command> = items.iter().map(|(_, c)| *c).collect();
        prop_assert_eq!(got, want);
    }

    /// One corrupted byte after the length is always caught: the command is never read.
    #[test]
    fn a_corrupted_byte_is_never_accepted(command in any_command(), at in 2usize..7, flip in 1u8..=255) {
        let mut frame = command.frame().unwrap();
        let at = at.min(frame.len() - 1);
        frame[at] ^= flip;
        let mut parser = Parser::new();
        let mut out = parser.feed(&frame);
        out.extend(parser.flush());
        prop_assert!(out.iter().all(|p| p.bytes().len() < frame.len() || p.payload().is_none()));
        prop_assert!(out.iter().filter_map(|p| p.payload()).all(|p| Command::decode(p) != Ok(command)));
    }
}
