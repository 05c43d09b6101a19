//! Connection strings: the three spellings users bring (mavlink crate, pymavlink/MAVProxy,
//! MAVSDK) parsed into one typed [`Endpoint`].
//!
//! | transport | mavlink crate | pymavlink / MAVProxy | MAVSDK |
//! |---|---|---|---|
//! | UDP, listen (learn the peer) | `udpin:IP:PORT` | `udp:IP:PORT`, `udpin:IP:PORT` | `udp://IP:PORT`, `udpin://IP:PORT` |
//! | UDP, fixed peer | `udpout:HOST:PORT` | `udpout:HOST:PORT` | `udpout://HOST:PORT` |
//! | UDP, broadcast | `udpbcast:IP:PORT` | `udpbcast:IP:PORT` | `udpbcast://IP:PORT` |
//! | TCP server | `tcpin:IP:PORT` | `tcpin:IP:PORT` | `tcpin://IP:PORT` |
//! | TCP client | `tcpout:HOST:PORT` | `tcp:HOST:PORT` | `tcp://HOST:PORT`, `tcpout://HOST:PORT` |
//! | serial | `serial:/dev/ttyX:BAUD` | `/dev/ttyACM0`, `/dev/ttyUSB0,57600`, `COM3` | `serial:///dev/ttyX:BAUD` |
//!
//! Listening addresses must be IP literals (an empty host or `localhost` are accepted as
//! `0.0.0.0` and `127.0.0.1`); remote hosts may be names and are resolved when the link is
//! opened, never here. IPv6 addresses are written in brackets (`udpin:[::]:14540`).
//!
//! Serial baud rates come from the string (`:BAUD` or `,BAUD` after the device) or from the
//! separate `baud` argument (a `--baud` flag); 57600 when neither gives one. Giving two
//! different rates is an error rather than a silent choice.

use std::fmt;
use std::net::{IpAddr, Ipv4Addr, SocketAddr};

/// Serial baud rate used when neither the connection string nor the caller gives one
/// (pymavlink's and MAVProxy's default).
pub const DEFAULT_BAUD: u32 = 57_600;

/// A remote host (name or IP literal, resolved when the link opens) and port.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub struct Remote {
    /// Host name or IP literal, without IPv6 brackets.
    pub host: String,
    /// UDP or TCP port, never 0.
    pub port: u16,
}

impl fmt::Display for Remote {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.host.contains(':') {
            write!(f, "[{}]:{}", self.host, self.port)
        } else {
            write!(f, "{}:{}", self.host, self.port)
        }
    }
}

/// Where a link connects or listens.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub enum Endpoint {
    /// Bind a UDP socket and wait for the peer to speak first; sends go nowhere until the
    /// peer is locked (see `Link::lock_peer`).
    UdpIn {
        /// Local address to bind (port 0 picks a free port).
        bind: SocketAddr,
    },
    /// Send UDP to a fixed peer from an ephemeral local port.
    UdpOut {
        /// The peer.
        remote: Remote,
    },
    /// Send UDP to a broadcast address until a peer is locked, then to that peer only.
    UdpBcast {
        /// Broadcast address and port.
        broadcast: SocketAddr,
    },
    /// Listen for TCP clients, one at a time; a new client is accepted after a disconnect.
    TcpIn {
        /// Local address to listen on.
        bind: SocketAddr,
    },
    /// Connect to a TCP server.
    TcpOut {
        /// The server.
        remote: Remote,
    },
    /// A serial device, 8N1 without flow control.
    Serial {
        /// Device path (`/dev/ttyACM0`, `COM3`).
        path: String,
        /// Baud rate, > 0.
        baud: u32,
    },
}

impl fmt::Display for Endpoint {
    /// The canonical mavlink-crate spelling, which [`parse_endpoint`] reads back.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Endpoint::UdpIn { bind } => write!(f, "udpin:{bind}"),
            Endpoint::UdpOut { remote } => write!(f, "udpout:{remote}"),
            Endpoint::UdpBcast { broadcast } => write!(f, "udpbcast:{broadcast}"),
            Endpoint::TcpIn { bind } => write!(f, "tcpin:{bind}"),
            Endpoint::TcpOut { remote } => write!(f, "tcpout:{remote}"),
            Endpoint::Serial { path, baud } => write!(f, "serial:{path}:{baud}"),
        }
    }
}

/// Why a connection string was refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum EndpointError {
    /// Nothing was given.
    #[error(
        "empty connection string (expected e.g. udpin:0.0.0.0:14540 or serial:/dev/ttyACM0:57600)"
    )]
    Empty,
    /// The scheme is none of the known ones.
    #[error(
        "`{input}`: unknown connection type `{scheme}` (expected udpin, udpout, udpbcast, \
         tcpin, tcpout, serial, udp, tcp, a device path, or the same with `://`)"
    )]
    UnknownScheme {
        /// The whole string.
        input: String,
        /// The part before `:` or `://`.
        scheme: String,
    },
    /// `HOST:PORT` had no port.
    #[error("`{input}`: missing `:PORT` after the address")]
    MissingPort {
        /// The whole string.
        input: String,
    },
    /// The port is not a number in 0..=65535.
    #[error("`{input}`: `{port}` is not a port number (0-65535)")]
    BadPort {
        /// The whole string.
        input: String,
        /// The offending text.
        port: String,
    },
    /// A remote endpoint named port 0.
    #[error("`{input}`: port 0 cannot be connected to")]
    ZeroPort {
        /// The whole string.
        input: String,
    },
    /// A remote endpoint had an empty host.
    #[error("`{input}`: missing host before `:PORT`")]
    EmptyHost {
        /// The whole string.
        input: String,
    },
    /// A listening or broadcast endpoint named a host name instead of an IP address.
    #[error(
        "`{input}`: `{host}` is not an IP address; listening and broadcast endpoints need an \
         IP literal such as 0.0.0.0, 127.0.0.1 or [::]"
    )]
    NeedsIp {
        /// The whole string.
        input: String,
        /// The offending host.
        host: String,
    },
    /// A serial endpoint without a device.
    #[error("`{input}`: missing serial device path")]
    EmptyDevice {
        /// The whole string.
        input: String,
    },
    /// The baud rate was 0.
    #[error("baud rate must be greater than 0")]
    ZeroBaud,
    /// The connection string and the separate argument disagree.
    #[error(
        "the connection string says {in_string} baud but the baud argument says {argument}; \
         give one of them"
    )]
    ConflictingBaud {
        /// Baud rate in the string.
        in_string: u32,
        /// Baud rate from the separate argument.
        argument: u32,
    },
}

/// Parses a connection string in any of the supported spellings (see the module doc).
///
/// `baud` is the separate baud-rate argument; it only applies to serial endpoints.
pub fn parse_endpoint(input: &str, baud: Option<u32>) -> Result<Endpoint, EndpointError> {
    let s = input.trim();
    if s.is_empty() {
        return Err(EndpointError::Empty);
    }
    if baud == Some(0) {
        return Err(EndpointError::ZeroBaud);
    }
    if let Some((scheme, rest)) = s.split_once("://") {
        return match scheme.to_ascii_lowercase().as_str() {
            "serial" => serial(s, rest, baud),
            other => network(s, other, rest),
        };
    }
    if looks_like_device(s) {
        return serial(s, s, baud);
    }
    match s.split_once(':') {
        Some((scheme, rest)) => match scheme.to_ascii_lowercase().as_str() {
            "serial" => serial(s, rest, baud),
            other => network(s, other, rest),
        },
        None => Err(EndpointError::UnknownScheme {
            input: s.to_owned(),
            scheme: s.to_owned(),
        }),
    }
}

/// A bare device path: unix `/dev/...` style or a Windows `COMn` port (pymavlink spelling).
fn looks_like_device(s: &str) -> bool {
    if s.starts_with('/') {
        return true;
    }
    let upper = s.get(..3).map(str::to_ascii_uppercase);
    upper.as_deref() == Some("COM")
        && s[3..]
            .split([',', ':'])
            .next()
            .is_some_and(|n| !n.is_empty() && n.bytes().all(|b| b.is_ascii_digit()))
}

fn network(input: &str, scheme: &str, rest: &str) -> Result<Endpoint, EndpointError> {
    match scheme {
        "udp" | "udpin" => Ok(Endpoint::UdpIn {
            bind: local_addr(input, rest)?,
        }),
        "udpout" => Ok(Endpoint::UdpOut {
            remote: remote(input, rest)?,
        }),
        "udpbcast" => Ok(Endpoint::UdpBcast {
            broadcast: local_addr(input, rest)?,
        }),
        "tcpin" => Ok(Endpoint::TcpIn {
            bind: local_addr(input, rest)?,
        }),
        "tcp" | "tcpout" => Ok(Endpoint::TcpOut {
            remote: remote(input, rest)?,
        }),
        _ => Err(EndpointError::UnknownScheme {
            input: input.to_owned(),
            scheme: scheme.to_owned(),
        }),
    }
}

/// Splits `HOST:PORT` or `[V6]:PORT` into the host (brackets removed) and the port text.
fn split_host_port<'a>(input: &str, s: &'a str) -> Result<(&'a str, &'a str), EndpointError> {
    let missing = || EndpointError::MissingPort {
        input: input.to_owned(),
    };
    if let Some(bracketed) = s.strip_prefix('[') {
        let (host, after) = bracketed.split_once(']').ok_or_else(missing)?;
        let port = after.strip_prefix(':').ok_or_else(missing)?;
        return Ok((host, port));
    }
    s.rsplit_once(':').ok_or_else(missing)
}

fn port(input: &str, text: &str) -> Result<u16, EndpointError> {
    text.parse().map_err(|_| EndpointError::BadPort {
        input: input.to_owned(),
        port: text.to_owned(),
    })
}

/// A local (bind or broadcast) address: an IP literal, with an empty host meaning "any".
fn local_addr(input: &str, rest: &str) -> Result<SocketAddr, EndpointError> {
    let (host, port_text) = split_host_port(input, rest)?;
    let port = port(input, port_text)?;
    let ip = match host {
        "" => IpAddr::V4(Ipv4Addr::UNSPECIFIED),
        h if h.eq_ignore_ascii_case("localhost") => IpAddr::V4(Ipv4Addr::LOCALHOST),
        h => h.parse().map_err(|_| EndpointError::NeedsIp {
            input: input.to_owned(),
            host: h.to_owned(),
        })?,
    };
    Ok(SocketAddr::new(ip, port))
}

fn remote(input: &str, rest: &str) -> Result<Remote, EndpointError> {
    let (host, port_text) = split_host_port(input, rest)?;
    if host.is_empty() {
        return Err(EndpointError::EmptyHost {
            input: input.to_owned(),
        });
    }
    let port = port(input, port_text)?;
    if port == 0 {
        return Err(EndpointError::ZeroPort {
            input: input.to_owned(),
        });
    }
    Ok(Remote {
        host: host.to_owned(),
        port,
    })
}

/// `DEVICE`, `DEVICE:BAUD` or `DEVICE,BAUD`. A suffix counts as a baud rate only if it is all
/// digits, so device paths with colons (`/dev/serial/by-path/pci-0000:00:14.0-...`) survive.
fn serial(input: &str, rest: &str, baud_arg: Option<u32>) -> Result<Endpoint, EndpointError> {
    let (path, in_string) = match rest.rsplit_once([',', ':']) {
        Some((path, suffix))
            if !suffix.is_empty() && suffix.bytes().all(|b| b.is_ascii_digit()) =>
        {
            // All digits: only overflow can fail, and such a rate is no rate at all.
            let baud: u32 = suffix.parse().map_err(|_| EndpointError::ZeroBaud)?;
            (path, Some(baud))
        }
        _ => (rest, None),
    };
    if path.is_empty() {
        return Err(EndpointError::EmptyDevice {
            input: input.to_owned(),
        });
    }
    let baud = match (in_string, baud_arg) {
        (Some(a), Some(b)) if a != b => {
            return Err(EndpointError::ConflictingBaud {
                in_string: a,
                argument: b,
            });
        }
        (Some(b), _) | (None, Some(b)) => b,
        (None, None) => DEFAULT_BAUD,
    };
    if baud == 0 {
        return Err(EndpointError::ZeroBaud);
    }
    Ok(Endpoint::Serial {
        path: path.to_owned(),
        baud,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sa(s: &str) -> SocketAddr {
        s.parse().expect("test address")
    }

    fn remote_ep(host: &str, port: u16) -> Remote {
        Remote {
            host: host.to_owned(),
            port,
        }
    }

    #[test]
    fn mavlink_crate_spellings() {
        assert_eq!(
            parse_endpoint("udpin:0.0.0.0:14540", None),
            Ok(Endpoint::UdpIn {
                bind: sa("0.0.0.0:14540")
            })
        );
        assert_eq!(
            parse_endpoint("udpout:127.0.0.1:14580", None),
            Ok(Endpoint::UdpOut {
                remote: remote_ep("127.0.0.1", 14580)
            })
        );
        assert_eq!(
            parse_endpoint("udpbcast:192.168.1.255:14550", None),
            Ok(Endpoint::UdpBcast {
                broadcast: sa("192.168.1.255:14550")
            })
        );
        assert_eq!(
            parse_endpoint("tcpin:0.0.0.0:5760", None),
            Ok(Endpoint::TcpIn {
                bind: sa("0.0.0.0:5760")
            })
        );
        assert_eq!(
            parse_endpoint("tcpout:sitl.local:5760", None),
            Ok(Endpoint::TcpOut {
                remote: remote_ep("sitl.local", 5760)
            })
        );
        assert_eq!(
            parse_endpoint("serial:/dev/ttyACM0:921600", None),
            Ok(Endpoint::Serial {
                path: "/dev/ttyACM0".into(),
                baud: 921_600
            })
        );
    }

    #[test]
    fn pymavlink_spellings() {
        assert_eq!(
            parse_endpoint("udp:127.0.0.1:14540", None),
            Ok(Endpoint::UdpIn {
                bind: sa("127.0.0.1:14540")
            })
        );
        assert_eq!(
            parse_endpoint("udpin:0.0.0.0:14550", None),
            Ok(Endpoint::UdpIn {
                bind: sa("0.0.0.0:14550")
            })
        );
        assert_eq!(
            parse_endpoint("udpout:localhost:14550", None),
            Ok(Endpoint::UdpOut {
                remote: remote_ep("localhost", 14550)
            })
        );
        assert_eq!(
            parse_endpoint("tcp:127.0.0.1:5760", None),
            Ok(Endpoint::TcpOut {
                remote: remote_ep("127.0.0.1", 5760)
            })
        );
        assert_eq!(
            parse_endpoint("tcpin:0.0.0.0:5762", None),
            Ok(Endpoint::TcpIn {
                bind: sa("0.0.0.0:5762")
            })
        );
        assert_eq!(
            parse_endpoint("/dev/ttyACM0", None),
            Ok(Endpoint::Serial {
                path: "/dev/ttyACM0".into(),
                baud: DEFAULT_BAUD
            })
        );
        assert_eq!(
            parse_endpoint("/dev/ttyACM0", Some(115_200)),
            Ok(Endpoint::Serial {
                path: "/dev/ttyACM0".into(),
                baud: 115_200
            })
        );
        assert_eq!(
            parse_endpoint("/dev/ttyUSB0,57600", None),
            Ok(Endpoint::Serial {
                path: "/dev/ttyUSB0".into(),
                baud: 57_600
            })
        );
        assert_eq!(
            parse_endpoint("COM3", Some(57_600)),
            Ok(Endpoint::Serial {
                path: "COM3".into(),
                baud: 57_600
            })
        );
    }

    #[test]
    fn mavsdk_spellings() {
        assert_eq!(
            parse_endpoint("udp://:14540", None),
            Ok(Endpoint::UdpIn {
                bind: sa("0.0.0.0:14540")
            })
        );
        assert_eq!(
            parse_endpoint("udpin://0.0.0.0:14540", None),
            Ok(Endpoint::UdpIn {
                bind: sa("0.0.0.0:14540")
            })
        );
        assert_eq!(
            parse_endpoint("udpout://10.0.0.2:14540", None),
            Ok(Endpoint::UdpOut {
                remote: remote_ep("10.0.0.2", 14540)
            })
        );
        assert_eq!(
            parse_endpoint("tcp://127.0.0.1:5760", None),
            Ok(Endpoint::TcpOut {
                remote: remote_ep("127.0.0.1", 5760)
            })
        );
        assert_eq!(
            parse_endpoint("serial:///dev/ttyUSB0:57600", None),
            Ok(Endpoint::Serial {
                path: "/dev/ttyUSB0".into(),
                baud: 57_600
            })
        );
    }

    #[test]
    fn ipv6_and_port_zero_for_listeners() {
        assert_eq!(
            parse_endpoint("udpin:[::1]:0", None),
            Ok(Endpoint::UdpIn {
                bind: sa("[::1]:0")
            })
        );
        assert_eq!(
            parse_endpoint("udpout://[fe80::1]:14540", None),
            Ok(Endpoint::UdpOut {
                remote: remote_ep("fe80::1", 14540)
            })
        );
        assert_eq!(
            parse_endpoint("udpin:localhost:14540", None),
            Ok(Endpoint::UdpIn {
                bind: sa("127.0.0.1:14540")
            })
        );
    }

    #[test]
    fn display_round_trips() {
        for s in [
            "udpin:0.0.0.0:14540",
            "udpout:example.org:14550",
            "udpout:[::1]:14550",
            "udpbcast:10.0.0.255:14550",
            "tcpin:127.0.0.1:5760",
            "tcpout:127.0.0.1:5760",
            "serial:/dev/ttyACM0:57600",
        ] {
            let ep = parse_endpoint(s, None).expect(s);
            assert_eq!(ep.to_string(), s);
            assert_eq!(parse_endpoint(&ep.to_string(), None), Ok(ep));
        }
    }

    #[test]
    fn device_paths_with_colons_keep_their_colons() {
        let path = "/dev/serial/by-path/pci-0000:00:14.0-usb-0:1.2:1.0";
        assert_eq!(
            parse_endpoint(path, None),
            Ok(Endpoint::Serial {
                path: path.into(),
                baud: DEFAULT_BAUD
            })
        );
    }

    #[test]
    fn clear_errors() {
        assert_eq!(parse_endpoint("  ", None), Err(EndpointError::Empty));
        assert!(matches!(
            parse_endpoint("udpx:1.2.3.4:5", None),
            Err(EndpointError::UnknownScheme { scheme, .. }) if scheme == "udpx"
        ));
        assert!(matches!(
            parse_endpoint("bogus", None),
            Err(EndpointError::UnknownScheme { .. })
        ));
        assert!(matches!(
            parse_endpoint("udpin:0.0.0.0", None),
            Err(EndpointError::MissingPort { .. })
        ));
        assert!(matches!(
            parse_endpoint("udpin:0.0.0.0:x", None),
            Err(EndpointError::BadPort { .. })
        ));
        assert!(matches!(
            parse_endpoint("udpin:[::1]", None),
            Err(EndpointError::MissingPort { .. })
        ));
        assert!(matches!(
            parse_endpoint("tcpout:host:99999", None),
            Err(EndpointError::BadPort { port, .. }) if port == "99999"
        ));
        assert!(matches!(
            parse_endpoint("udpout:host:0", None),
            Err(EndpointError::ZeroPort { .. })
        ));
        assert!(matches!(
            parse_endpoint("udpout::14550", None),
            Err(EndpointError::EmptyHost { .. })
        ));
        assert!(matches!(
            parse_endpoint("udpin:vehicle.local:14540", None),
            Err(EndpointError::NeedsIp { host, .. }) if host == "vehicle.local"
        ));
        assert_eq!(
            parse_endpoint("/dev/ttyUSB0,57600", Some(115_200)),
            Err(EndpointError::ConflictingBaud {
                in_string: 57_600,
                argument: 115_200
            })
        );
        assert_eq!(
            parse_endpoint("/dev/ttyUSB0:0", None),
            Err(EndpointError::ZeroBaud)
        );
        assert_eq!(
            parse_endpoint("/dev/ttyUSB0", Some(0)),
            Err(EndpointError::ZeroBaud)
        );
        assert!(matches!(
            parse_endpoint("serial::57600", None),
            Err(EndpointError::EmptyDevice { .. })
        ));
        let msg = parse_endpoint("udpin:vehicle.local:14540", None)
            .expect_err("host name")
            .to_string();
        assert!(msg.contains("IP literal"), "{msg}");
    }
}
