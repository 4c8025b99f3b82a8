//! Cursors over a model file's parameter data, read in place and in forward order: the f32
//! graphs take their tensors from a [`ParamStream`], the int8 graphs their records from a
//! [`Blob`]. Both stop with [`Error::Params`] when the data runs out.

use crate::error::Error;
use crate::nn::{F32Slice, I32Slice, I8Slice};
use crate::quant::QParams;

/// A cursor over f32 parameters stored in forward order.
#[derive(Clone, Copy, Debug)]
pub struct ParamStream<'a> {
    data: F32Slice<'a>,
    pos: usize,
}

impl<'a> ParamStream<'a> {
    pub fn new(data: F32Slice<'a>) -> Self {
        ParamStream { data, pos: 0 }
    }
    /// The next `n` values.
    pub fn take(&mut self, n: usize) -> Result<F32Slice<'a>, Error> {
        let left = self.data.len() - self.pos;
        if n > left {
            return Err(Error::Params {
                expected: n,
                got: left,
            });
        }
        let s = self.data.slice(self.pos, n);
        self.pos += n;
        Ok(s)
    }
    /// Values not yet consumed.
    pub fn remaining(&self) -> usize {
        self.data.len() - self.pos
    }
}

/// Bytes of one stored `QParams`.
pub const Q_LEN: usize = 8;
/// Entries of a Mish table.
pub const TABLE_LEN: usize = 256;

/// A cursor over an int8 parameter blob.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Blob<'a> {
    bytes: &'a [u8],
    pub(crate) pos: usize,
}

impl<'a> Blob<'a> {
    pub(crate) fn new(bytes: &'a [u8]) -> Self {
        Blob { bytes, pos: 0 }
    }
    pub(crate) fn remaining(&self) -> usize {
        self.bytes.len() - self.pos
    }
    fn bytes(&mut self, n: usize) -> Result<&'a [u8], Error> {
        let left = self.bytes.len() - self.pos;
        if n > left {
            return Err(Error::Params {
                expected: n,
                got: left,
            });
        }
        let b = &self.bytes[self.pos..self.pos + n];
        self.pos += n;
        Ok(b)
    }
    pub(crate) fn i8s(&mut self, n: usize) -> Result<I8Slice<'a>, Error> {
        Ok(I8Slice::new(self.bytes(n)?))
    }
    pub(crate) fn i32s(&mut self, n: usize) -> Result<I32Slice<'a>, Error> {
        Ok(I32Slice::new(self.bytes(4 * n)?).expect("a multiple of 4"))
    }
    pub(crate) fn f32s(&mut self, n: usize) -> Result<F32Slice<'a>, Error> {
        Ok(F32Slice::new(self.bytes(4 * n)?).expect("a multiple of 4"))
    }
    pub(crate) fn q(&mut self) -> Result<QParams, Error> {
        let b = self.bytes(Q_LEN)?;
        Ok(QParams {
            scale: f32::from_le_bytes([b[0], b[1], b[2], b[3]]),
            zero_point: i32::from_le_bytes([b[4], b[5], b[6], b[7]]),
        })
    }
}
