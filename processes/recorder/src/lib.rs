//! What the recorder (`dpdl-record`) and the live view (`dpdl-view`) share: the names and
//! frames of the run they show ([`info`]) and the readers of the services they read
//! ([`ports`]). Both turn the wire messages into the same viewer channels
//! (`dpdl_dataset::view`), one into an MCAP file, the other onto a WebSocket.

pub mod info;
pub mod ports;
