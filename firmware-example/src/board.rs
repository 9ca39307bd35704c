//! Everything specific to one board lives here: the MPS2-AN386 as QEMU emulates it
//! (CMSDK APB UART0, FPGAIO LEDs, 25 MHz system clock). Porting to another board means
//! rewriting this module (and memory.x): the application only sees the embedded-hal /
//! embedded-io traits and [`Board`].

use core::convert::Infallible;
use core::ptr::{read_volatile, write_volatile};

use cortex_m::peripheral::{syst::SystClkSource, SYST};

/// System clock of the MPS2 FPGA images.
pub const SYSCLK_HZ: u32 = 25_000_000;

const UART0: usize = 0x4000_4000;
const UART_DATA: usize = 0x000;
const UART_STATE: usize = 0x004;
const UART_CTRL: usize = 0x008;
const UART_BAUDDIV: usize = 0x010;
const STATE_TX_FULL: u32 = 1 << 0;
const STATE_RX_FULL: u32 = 1 << 1;
const CTRL_TX_EN: u32 = 1 << 0;
const CTRL_RX_EN: u32 = 1 << 1;

const FPGAIO_LED: usize = 0x4002_8000;

fn reg(addr: usize) -> *mut u32 {
    addr as *mut u32
}

/// The CMSDK UART0, polled: `embedded_io::{Read, Write}`.
pub struct Uart(());

impl Uart {
    fn init(baud: u32) -> Self {
        // SAFETY: UART0's registers, owned by this driver (Board::take runs once).
        unsafe {
            write_volatile(reg(UART0 + UART_BAUDDIV), SYSCLK_HZ / baud);
            write_volatile(reg(UART0 + UART_CTRL), CTRL_TX_EN | CTRL_RX_EN);
        }
        Uart(())
    }

    fn state(&self) -> u32 {
        // SAFETY: read of a UART0 status register.
        unsafe { read_volatile(reg(UART0 + UART_STATE)) }
    }
}

impl embedded_io::ErrorType for Uart {
    type Error = Infallible;
}

impl embedded_io::Read for Uart {
    /// Blocks for the first byte, then returns what is already waiting.
    fn read(&mut self, buf: &mut [u8]) -> Result<usize, Infallible> {
        let mut n = 0;
        while n < buf.len() {
            if self.state() & STATE_RX_FULL == 0 {
                if n > 0 {
                    break;
                }
                continue;
            }
            // SAFETY: read of the UART0 data register (pops the received byte).
            buf[n] = unsafe { read_volatile(reg(UART0 + UART_DATA)) } as u8;
            n += 1;
        }
        Ok(n)
    }
}

impl embedded_io::Write for Uart {
    fn write(&mut self, buf: &[u8]) -> Result<usize, Infallible> {
        for &b in buf {
            while self.state() & STATE_TX_FULL != 0 {}
            // SAFETY: write of the UART0 data register.
            unsafe { write_volatile(reg(UART0 + UART_DATA), b as u32) };
        }
        Ok(buf.len())
    }

    fn flush(&mut self) -> Result<(), Infallible> {
        while self.state() & STATE_TX_FULL != 0 {}
        Ok(())
    }
}

/// FPGAIO LED 0 as an `embedded_hal::digital::OutputPin`.
pub struct StatusLed(());

impl embedded_hal::digital::ErrorType for StatusLed {
    type Error = Infallible;
}

impl embedded_hal::digital::OutputPin for StatusLed {
    fn set_high(&mut self) -> Result<(), Infallible> {
        // SAFETY: FPGAIO LED register, owned by this driver.
        unsafe { write_volatile(reg(FPGAIO_LED), read_volatile(reg(FPGAIO_LED)) | 1) };
        Ok(())
    }
    fn set_low(&mut self) -> Result<(), Infallible> {
        // SAFETY: as above.
        unsafe { write_volatile(reg(FPGAIO_LED), read_volatile(reg(FPGAIO_LED)) & !1) };
        Ok(())
    }
}

/// SysTick as a free-running down-counter: a delay (`embedded_hal::delay::DelayNs`) and
/// a tick source for measuring the per-query cost. Under QEMU with `-icount shift=0`
/// one instruction advances virtual time by 1 ns, so a tick is 40 instructions.
pub struct Clock {
    syst: SYST,
}

impl Clock {
    const RELOAD: u32 = 0x00FF_FFFF;

    fn new(mut syst: SYST) -> Self {
        syst.set_clock_source(SystClkSource::Core);
        syst.set_reload(Self::RELOAD);
        syst.clear_current();
        syst.enable_counter();
        Clock { syst }
    }

    /// Current counter value (counts down, wraps every 2²⁴ ticks).
    pub fn now(&self) -> u32 {
        SYST::get_current()
    }

    /// Ticks from `start` to now (correct for spans under 2²⁴ ticks, 0.67 s at 25 MHz).
    pub fn ticks_since(&self, start: u32) -> u32 {
        start.wrapping_sub(self.now()) & Self::RELOAD
    }

    /// Instructions from `start` to now, as QEMU's icount clock counts them.
    pub fn instructions_since(&self, start: u32) -> u64 {
        self.ticks_since(start) as u64 * (1_000_000_000 / SYSCLK_HZ) as u64
    }
}

impl embedded_hal::delay::DelayNs for Clock {
    fn delay_ns(&mut self, ns: u32) {
        let ticks =
            (ns as u64 * SYSCLK_HZ as u64 / 1_000_000_000).min(Self::RELOAD as u64 / 2) as u32;
        let start = self.now();
        while self.ticks_since(start) < ticks {}
        let _ = &self.syst;
    }
}

/// The board's peripherals, handed out once.
pub struct Board {
    /// Serial link to the companion computer.
    pub uart: Uart,
    /// Status LED.
    pub led: StatusLed,
    /// Delay and tick counter.
    pub clock: Clock,
}

impl Board {
    /// Takes the peripherals (panics if called twice, like `cortex_m::Peripherals::take`).
    pub fn take() -> Board {
        let cp = cortex_m::Peripherals::take().expect("Board::take called once");
        Board {
            uart: Uart::init(115_200),
            led: StatusLed(()),
            clock: Clock::new(cp.SYST),
        }
    }
}

/// Stack painting, to measure the stack's high-water mark: the region below the current
/// stack pointer is filled with a pattern at boot; the lowest overwritten word later
/// tells how deep the stack went.
pub struct StackProbe {
    low: usize,
    top: usize,
}

const PAINT: u32 = 0xA5A5_A5A5;
/// How much stack below the boot-time stack pointer is painted (the statics sit far below).
const PAINT_BYTES: usize = 64 * 1024;

extern "C" {
    static _stack_start: u32;
    static __euninit: u32;
}

impl StackProbe {
    /// Paints the stack below the current stack pointer (minus a margin for this frame).
    #[inline(never)]
    pub fn paint() -> StackProbe {
        let top = core::ptr::addr_of!(_stack_start) as usize;
        let statics_end = core::ptr::addr_of!(__euninit) as usize;
        let sp = cortex_m::register::msp::read() as usize - 256;
        let low = sp.saturating_sub(PAINT_BYTES).max(statics_end);
        let mut a = low & !3;
        while a < sp {
            // SAFETY: unused stack between the statics and the live stack frames.
            unsafe { write_volatile(a as *mut u32, PAINT) };
            a += 4;
        }
        StackProbe { low: low & !3, top }
    }

    /// Bytes of stack used so far (deepest point since `paint`).
    pub fn used(&self) -> usize {
        let mut a = self.low;
        // SAFETY: reads of the painted stack region.
        while a < self.top && unsafe { read_volatile(a as *const u32) } == PAINT {
            a += 4;
        }
        self.top - a
    }
}

/// Ends the program: under QEMU, a semihosting exit with `code`; on a board, a reset.
pub fn exit(code: i32) -> ! {
    #[cfg(feature = "qemu")]
    semihosting::process::exit(code);
    #[cfg(not(feature = "qemu"))]
    {
        let _ = code;
        cortex_m::peripheral::SCB::sys_reset()
    }
}
