//! A network namespace joined to the host by a veth pair, for a test that cuts a link
//! without a word: with the host's end down, packets vanish and no TCP connection closes,
//! so Zenoh sees the loss only when its lease runs out, as with a cable pulled. Needs root
//! (`ip netns`); removed when dropped.

use std::process::Command;

pub struct Netns {
    pub name: String,
    host_if: String,
    /// `10.a.b`: the host's end is `.1`, the namespace's `.2`.
    net: [u8; 2],
}

fn ip(args: &[&str]) {
    let out = Command::new("ip").args(args).output().expect("the `ip` command (iproute2)");
    assert!(out.status.success(), "ip {}: {}", args.join(" "), String::from_utf8_lossy(&out.stderr));
}

impl Netns {
    /// `<prefix><tag>` (at most 14 characters: interface names are short), with
    /// `10.<net>.1` on the host side and `10.<net>.2` inside.
    pub fn new(prefix: &str, tag: u32, net: [u8; 2]) -> Netns {
        let name = format!("{prefix}{tag}");
        assert!(name.len() <= 14, "namespace name {name} too long for its interfaces");
        let host_if = format!("{name}h");
        let ns_if = format!("{name}c");
        let _ = Command::new("ip").args(["netns", "del", &name]).status();
        let _ = Command::new("ip").args(["link", "del", &host_if]).status();
        let [a, b] = net;
        ip(&["netns", "add", &name]);
        ip(&["link", "add", &host_if, "type", "veth", "peer", "name", &ns_if]);
        ip(&["link", "set", &ns_if, "netns", &name]);
        ip(&["addr", "add", &format!("10.{a}.{b}.1/30"), "dev", &host_if]);
        ip(&["link", "set", &host_if, "up"]);
        ip(&["netns", "exec", &name, "ip", "addr", "add", &format!("10.{a}.{b}.2/30"), "dev", &ns_if]);
        ip(&["netns", "exec", &name, "ip", "link", "set", &ns_if, "up"]);
        ip(&["netns", "exec", &name, "ip", "link", "set", "lo", "up"]);
        Netns { name, host_if, net }
    }

    /// The host's address on the link.
    pub fn host_addr(&self) -> String {
        format!("10.{}.{}.1", self.net[0], self.net[1])
    }

    /// The namespace's address on the link.
    pub fn inside_addr(&self) -> String {
        format!("10.{}.{}.2", self.net[0], self.net[1])
    }

    /// Puts the host's end of the link up or down.
    pub fn link(&self, up: bool) {
        ip(&["link", "set", &self.host_if, if up { "up" } else { "down" }]);
    }

    /// `ip netns exec <name> program args...`, as arguments to `ip`.
    pub fn exec_args(&self, program: &str, args: &[String]) -> Vec<String> {
        let mut v = vec!["netns".to_string(), "exec".into(), self.name.clone(), program.to_string()];
        v.extend(args.iter().cloned());
        v
    }
}

impl Drop for Netns {
    fn drop(&mut self) {
        let _ = Command::new("ip").args(["link", "del", &self.host_if]).status();
        let _ = Command::new("ip").args(["netns", "del", &self.name]).status();
    }
}
