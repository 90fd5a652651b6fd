//! The services a bridge carries, each by its wire type: read from this prefix into bytes
//! for the link ([`Outgoing`]), or bytes from the link published into this prefix
//! ([`Incoming`]). On the link a message is its `#[repr(C)]` bytes and an image is its
//! `ImageHeader`'s bytes followed by its pixels: nothing re-encoded, headers and traces as
//! they were published.

use anyhow::{Result, bail};
use dpdl_rt::{Pipeline, Reader, RtError, StreamKind, Writer};
use shm_types::{
    Delivery, Image, ImageHeader, Message, Topic, from_wire_bytes, service, topic, wire_bytes,
};

/// A service read from this prefix.
pub trait Outgoing {
    /// The service's name (`camera/rgb`).
    fn service(&self) -> &'static str;
    /// The listener to wake the loop on.
    fn listener(&self) -> &iceoryx2::port::listener::Listener<iceoryx2::prelude::ipc::Service>;
    /// Every sample that arrived, as link bytes (copied out of shared memory once, and
    /// handed on), to `send`.
    fn drain(&self, send: &mut dyn FnMut(Vec<u8>)) -> Result<()>;
    /// Samples lost before the bridge read them (its queue overwritten).
    fn gaps(&self) -> u64;
}

/// A service published into this prefix.
pub trait Incoming {
    /// Publishes one sample from link bytes, its header as it came; refuses bytes that are
    /// not a sample of this service's type.
    fn publish(&self, bytes: &[u8]) -> Result<()>;
    /// Hands a reader that joined late the last sample (state services).
    fn serve_late_joiners(&self) -> Result<()>;
}

struct MessageOut<T: Message> {
    service: &'static str,
    reader: Reader<T>,
}

impl<T: Message> Outgoing for MessageOut<T> {
    fn service(&self) -> &'static str {
        self.service
    }
    fn listener(&self) -> &iceoryx2::port::listener::Listener<iceoryx2::prelude::ipc::Service> {
        self.reader.listener()
    }
    fn drain(&self, send: &mut dyn FnMut(Vec<u8>)) -> Result<()> {
        self.reader.drain(|m| send(wire_bytes(m).to_vec()))?;
        Ok(())
    }
    fn gaps(&self) -> u64 {
        self.reader.seq_gaps()
    }
}

struct ImageOut {
    service: &'static str,
    reader: Reader<Image>,
}

impl Outgoing for ImageOut {
    fn service(&self) -> &'static str {
        self.service
    }
    fn listener(&self) -> &iceoryx2::port::listener::Listener<iceoryx2::prelude::ipc::Service> {
        self.reader.listener()
    }
    fn drain(&self, send: &mut dyn FnMut(Vec<u8>)) -> Result<()> {
        self.reader.clear_events()?;
        loop {
            let frame = match self.reader.receive() {
                Ok(Some(f)) => f,
                Ok(None) => return Ok(()),
                // An image that does not match its own header is not carried.
                Err(RtError::BadImage { .. }) => continue,
                Err(e) => return Err(e.into()),
            };
            let header = wire_bytes(frame.header());
            let mut bytes = Vec::with_capacity(header.len() + frame.pixels().len());
            bytes.extend_from_slice(header);
            bytes.extend_from_slice(frame.pixels());
            send(bytes);
        }
    }
    fn gaps(&self) -> u64 {
        self.reader.seq_gaps()
    }
}

struct MessageIn<T: Message> {
    service: &'static str,
    writer: Writer<T>,
}

impl<T: Message> Incoming for MessageIn<T> {
    fn publish(&self, bytes: &[u8]) -> Result<()> {
        let Some(msg) = from_wire_bytes::<T>(bytes) else {
            bail!(
                "{}: {} bytes from the link, a sample is {}",
                self.service,
                bytes.len(),
                size_of::<T>()
            );
        };
        Ok(self.writer.forward(&msg)?)
    }
    fn serve_late_joiners(&self) -> Result<()> {
        self.writer.serve_late_joiners()?;
        Ok(())
    }
}

struct ImageIn {
    writer: Writer<Image>,
}

impl Incoming for ImageIn {
    fn publish(&self, bytes: &[u8]) -> Result<()> {
        let n = size_of::<ImageHeader>();
        let Some(header) = bytes.get(..n).and_then(from_wire_bytes::<ImageHeader>) else {
            bail!(
                "an image of {} bytes from the link has no header",
                bytes.len()
            );
        };
        Ok(self.writer.forward_from_slice(&header, &bytes[n..])?)
    }
    fn serve_late_joiners(&self) -> Result<()> {
        Ok(())
    }
}

/// Camera images a bridge reader may hold queued before they are overwritten.
const IMAGE_QUEUE: usize = 4;
/// Messages likewise.
const MESSAGE_QUEUE: usize = 16;

fn message_out<T: Message>(p: &Pipeline, t: Topic<T>) -> Result<Box<dyn Outgoing>> {
    Ok(Box::new(MessageOut {
        service: t.name(),
        reader: p.reader(t, StreamKind::Queue(MESSAGE_QUEUE))?,
    }))
}

fn image_out(p: &Pipeline, t: Topic<Image>) -> Result<Box<dyn Outgoing>> {
    Ok(Box::new(ImageOut {
        service: t.name(),
        reader: p.image_reader(t, IMAGE_QUEUE)?,
    }))
}

fn message_in<T: Message>(p: &Pipeline, t: Topic<T>) -> Result<Box<dyn Incoming>> {
    Ok(Box::new(MessageIn {
        service: t.name(),
        writer: p.writer(t)?,
    }))
}

/// A reader of `name` in `p`'s prefix.
pub fn outgoing(p: &Pipeline, name: &str) -> Result<Box<dyn Outgoing>> {
    match name {
        service::CAMERA_RGB => image_out(p, topic::CAMERA_RGB),
        service::CAMERA_DEPTH => image_out(p, topic::CAMERA_DEPTH),
        service::CAMERA_SEG => image_out(p, topic::CAMERA_SEG),
        service::JOINT_STATE => message_out(p, topic::JOINT_STATE),
        service::JOINT_COMMAND => message_out(p, topic::JOINT_COMMAND),
        service::WORLD_TRUTH => message_out(p, topic::WORLD_TRUTH),
        service::PREDICATES => message_out(p, topic::PREDICATES),
        service::OPERATOR => message_out(p, topic::OPERATOR),
        service::DISTURBANCE => message_out(p, topic::DISTURBANCE),
        service::EPISODE => message_out(p, topic::EPISODE),
        other => bail!(unknown(other)),
    }
}

/// A writer of `name` in `p`'s prefix (images sized for `max_image_bytes` at first).
pub fn incoming(p: &Pipeline, name: &str, max_image_bytes: usize) -> Result<Box<dyn Incoming>> {
    let image = |t| -> Result<Box<dyn Incoming>> {
        Ok(Box::new(ImageIn {
            writer: p.image_writer(t, max_image_bytes)?,
        }))
    };
    match name {
        service::CAMERA_RGB => image(topic::CAMERA_RGB),
        service::CAMERA_DEPTH => image(topic::CAMERA_DEPTH),
        service::CAMERA_SEG => image(topic::CAMERA_SEG),
        service::JOINT_STATE => message_in(p, topic::JOINT_STATE),
        service::JOINT_COMMAND => message_in(p, topic::JOINT_COMMAND),
        service::WORLD_TRUTH => message_in(p, topic::WORLD_TRUTH),
        service::PREDICATES => message_in(p, topic::PREDICATES),
        service::OPERATOR => message_in(p, topic::OPERATOR),
        service::DISTURBANCE => message_in(p, topic::DISTURBANCE),
        service::EPISODE => message_in(p, topic::EPISODE),
        other => bail!(unknown(other)),
    }
}

/// Refuses a name outside the wire contract.
pub fn check(name: &str) -> Result<()> {
    if service::ALL.contains(&name) {
        Ok(())
    } else {
        bail!(unknown(name))
    }
}

/// Whether `name` keeps its last sample for late joiners.
pub fn is_state(name: &str) -> bool {
    topic::delivery_of(name) == Some(Delivery::State)
}

fn unknown(name: &str) -> String {
    format!(
        "no service {name:?} in the wire contract (services: {})",
        service::ALL.join(", ")
    )
}
