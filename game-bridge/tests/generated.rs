//! Generated stages over real TCP: a Hello naming `generated:SEED` plays that stage on a server
//! that loads no stage files, and a malformed name is refused with a message saying what is
//! wrong.

mod common;

use common::*;
use rally_game_bridge::{GameClient, SessionOptions};
use rally_proto::game::{client_message::Body, ErrorCode, Hello};
use rally_sim::Stage;

#[test]
fn a_hello_naming_a_generated_stage_plays_it() {
    // `test_config` leaves `allow_stage_files` off: generated names need no files.
    let server = start_server();
    let distance = expert_plays_like_in_process(server.local_addr(), "generated:42", 9);
    assert!(distance > 50.0, "{distance} m");
    let stage = Stage::load("generated:42").unwrap();

    // The theme spelled out names the same stage; the Welcome gives its one spelling.
    let theme = rally_sim::stage::generate::theme_name(stage.theme());
    let options = SessionOptions {
        stage: format!("generated:42:{theme}"),
        ..SessionOptions::default()
    };
    let (client, welcome) = GameClient::connect(server.local_addr(), &options, TIMEOUT).unwrap();
    assert_eq!(welcome.stage, "generated:42");
    client.close().unwrap();
}

#[test]
fn malformed_generated_names_are_refused_saying_why() {
    let server = start_server();
    let addr = server.local_addr();
    for (name, says) in [
        ("generated:", "the seed \"\" is not a whole number"),
        ("generated:abc", "the seed \"abc\" is not a whole number"),
        ("generated:1:lava", "no theme \"lava\""),
    ] {
        let mut stream = raw_connect(addr);
        send(
            &mut stream,
            Body::Hello(Hello {
                stage: name.into(),
                ..hello(0)
            }),
        );
        let (code, message) = expect_error(&mut stream);
        assert_eq!(code, ErrorCode::UnknownStage, "{name}: {message}");
        assert!(message.contains(says), "{name}: {message}");
        expect_closed(&mut stream);
    }
    assert_still_serves(addr);
}
