//! Cursors over a model file's parameter data, read in place and in forward order: the f32
//! graphs take their tensors from a [`ParamStream`], the int8 graphs their records from a
//! [`Blob`]. Both stop with [`Error::Params`] when the data runs out.
//!
//! An int8 record's byte layout is written once, with [`record!`] next to the kernels that
//! read it: the macro gives the record its size, its reader (views into the blob) and its
//! writer (the quantizer's), from one list of fields.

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
pub const Q_LEN: usize = QParams::STORED_LEN;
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
        Ok(QParams::from_le_bytes([
            b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7],
        ]))
    }
}

/// A writer's destination: called with the record's bytes in order.
pub type ByteSink<'s> = dyn FnMut(&[u8]) + 's;

/// Writes `q` as a record field ([`QParams::to_le_bytes`]).
pub(crate) fn put_q(out: &mut ByteSink<'_>, q: QParams) {
    out(&q.to_le_bytes());
}

/// Writes values through a small stack buffer (the core allocates nothing).
fn put_le<T: Copy, const N: usize>(out: &mut ByteSink<'_>, v: &[T], bytes: impl Fn(T) -> [u8; N]) {
    let mut buf = [0u8; 256];
    for chunk in v.chunks(256 / N) {
        for (dst, &x) in buf.chunks_exact_mut(N).zip(chunk) {
            dst.copy_from_slice(&bytes(x));
        }
        out(&buf[..N * chunk.len()]);
    }
}

pub(crate) fn put_i8s(out: &mut ByteSink<'_>, v: &[i8]) {
    put_le(out, v, i8::to_le_bytes);
}
pub(crate) fn put_i32s(out: &mut ByteSink<'_>, v: &[i32]) {
    put_le(out, v, i32::to_le_bytes);
}
pub(crate) fn put_f32s(out: &mut ByteSink<'_>, v: &[f32]) {
    put_le(out, v, f32::to_le_bytes);
}

/// Defines an int8 blob record from its fields in storage order: `name: q` (one
/// [`QParams`], [`Q_LEN`] bytes) or `name: i8 [count]`, `i32 [count]`, `f32 [count]`, counts
/// being expressions of the record's dimensions. It generates
/// - `Rec<'a>`, the record as read: a field per entry ([`QParams`] or a slice view into the
///   blob), with `Rec::len(dims) -> usize` (bytes) and the crate's `Rec::read(blob, dims)`;
/// - `RecOut<'v>`, the same fields as values to store (`QParams`, `&[i8]`, `&[i32]`,
///   `&[f32]`), with `RecOut::write(dims, sink)`, which checks each field's length first.
macro_rules! record {
    (@ty q, $l:lifetime) => { $crate::quant::QParams };
    (@ty i8, $l:lifetime) => { $crate::nn::I8Slice<$l> };
    (@ty i32, $l:lifetime) => { $crate::nn::I32Slice<$l> };
    (@ty f32, $l:lifetime) => { $crate::nn::F32Slice<$l> };
    (@out q, $l:lifetime) => { $crate::quant::QParams };
    (@out i8, $l:lifetime) => { &$l [i8] };
    (@out i32, $l:lifetime) => { &$l [i32] };
    (@out f32, $l:lifetime) => { &$l [f32] };
    (@len q) => { $crate::cursor::Q_LEN };
    (@len i8, $n:expr) => { $n };
    (@len i32, $n:expr) => { 4 * ($n) };
    (@len f32, $n:expr) => { 4 * ($n) };
    (@read $b:ident, q) => { $b.q()? };
    (@read $b:ident, i8, $n:expr) => { $b.i8s($n)? };
    (@read $b:ident, i32, $n:expr) => { $b.i32s($n)? };
    (@read $b:ident, f32, $n:expr) => { $b.f32s($n)? };
    (@check $v:expr, $what:expr, q) => { () };
    (@check $v:expr, $what:expr, $k:ident, $n:expr) => {
        $crate::error::check_len($what, $v.len(), $n)?
    };
    (@put $o:ident, $v:expr, q) => { $crate::cursor::put_q($o, $v) };
    (@put $o:ident, $v:expr, i8) => { $crate::cursor::put_i8s($o, $v) };
    (@put $o:ident, $v:expr, i32) => { $crate::cursor::put_i32s($o, $v) };
    (@put $o:ident, $v:expr, f32) => { $crate::cursor::put_f32s($o, $v) };
    (
        $(#[$doc:meta])*
        $name:ident, $out:ident ($($dim:ident),*) {
            $( $(#[$fdoc:meta])* $field:ident : $kind:ident $([$n:expr])? ),* $(,)?
        }
    ) => {
        $(#[$doc])*
        #[derive(Clone, Copy, Debug)]
        pub struct $name<'a> {
            $( $(#[$fdoc])* pub $field: record!(@ty $kind, 'a), )*
        }

        #[doc = concat!("The values of a [`", stringify!($name), "`] to store.")]
        #[derive(Clone, Copy, Debug)]
        pub struct $out<'v> {
            $( $(#[$fdoc])* pub $field: record!(@out $kind, 'v), )*
        }

        impl<'a> $name<'a> {
            /// Bytes of the record.
            #[allow(clippy::identity_op, unused_variables)]
            pub fn len($($dim: usize),*) -> usize {
                0 $( + record!(@len $kind $(, $n)?) )*
            }

            #[allow(unused_variables, dead_code)]
            pub(crate) fn read(
                blob: &mut $crate::cursor::Blob<'a>,
                $($dim: usize),*
            ) -> Result<Self, $crate::error::Error> {
                Ok($name { $( $field: record!(@read blob, $kind $(, $n)?), )* })
            }
        }

        impl $out<'_> {
            /// Appends the record to `out`; nothing is written unless every field's length
            /// matches the dimensions.
            #[allow(unused_variables)]
            pub fn write(
                &self,
                $($dim: usize,)*
                out: &mut $crate::cursor::ByteSink<'_>,
            ) -> Result<(), $crate::error::Error> {
                $(
                    record!(
                        @check self.$field,
                        concat!(stringify!($name), ".", stringify!($field)),
                        $kind $(, $n)?
                    );
                )*
                $( record!(@put out, self.$field, $kind); )*
                Ok(())
            }
        }
    };
}
pub(crate) use record;
