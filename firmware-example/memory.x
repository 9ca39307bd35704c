/* MPS2-AN386 (QEMU): the 4 MiB ZBT SRAM at 0 stands in for flash; data SRAM at 0x2000_0000.
   For a real board, change these two lines (see README: STM32H743, 2 MiB flash / 512 KiB AXI SRAM). */
MEMORY
{
  FLASH : ORIGIN = 0x00000000, LENGTH = 4M
  RAM   : ORIGIN = 0x20000000, LENGTH = 4M
}
