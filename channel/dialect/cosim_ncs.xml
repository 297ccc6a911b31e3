<?xml version="1.0"?>
<!--
  cosim-ncs MAVLink 2 dialect: sparse control vectors theta[k] (controller -> plant) and sampled plant
  states x[k] (sensor -> controller).

  minimal.xml is included so that pymavlink.mavutil (which expects HEARTBEAT and the MAV_* enums) works
  with this dialect. mavgen resolves <include> relative to this file, so channel/dialect/minimal.xml is a
  verbatim copy of pymavlink's dialects/v20/minimal.xml (pymavlink ships no message_definitions).

  Message ids 42100-42109 are reserved here: no pymavlink dialect uses them (icarous.xml owns 42000/42001).
  No extension fields on SPARSE_CONTROL / SPARSE_PLAN: a nonzero extension would stop MAVLink 2 payload
  truncation of the data array (a plan has a message of its own for that reason).
  Regenerate channel/dialect/cosim_ncs.py with `python tools/gen_dialect.py` (wire protocol 2.0).
-->
<mavlink>
  <include>minimal.xml</include>
  <version>1</version>
  <dialect>0</dialect>
  <enums>
    <enum name="COSIM_BASIS">
      <description>Kind of control vector theta.</description>
      <entry value="0" name="COSIM_BASIS_REAL">
        <description>theta in R^N; support = indices with theta != 0.</description>
      </entry>
      <entry value="1" name="COSIM_BASIS_COMPLEX">
        <description>Conjugate-symmetric theta in C^N, N = 2M+1; only m = 0..M is sent.</description>
      </entry>
    </enum>
    <enum name="COSIM_INDEX_CODING">
      <description>How the support (set of nonzero indices) is packed.</description>
      <entry value="0" name="COSIM_INDEX_CODING_FIXED">
        <description>s increasing indices of ceil(log2 n) bits each.</description>
      </entry>
      <entry value="1" name="COSIM_INDEX_CODING_BITMAP">
        <description>n-bit membership bitmap.</description>
      </entry>
      <entry value="2" name="COSIM_INDEX_CODING_ENUMERATIVE">
        <description>Rank of the support in the combinatorial number system, ceil(log2 C(n,s)) bits.</description>
      </entry>
    </enum>
    <enum name="COSIM_VALUE_CODING">
      <description>How the sent values are packed.</description>
      <entry value="0" name="COSIM_VALUE_CODING_FLOAT32">
        <description>IEEE 754 binary32, 32 bits per value.</description>
      </entry>
      <entry value="1" name="COSIM_VALUE_CODING_FLOAT16">
        <description>IEEE 754 binary16, 16 bits per value.</description>
      </entry>
      <entry value="2" name="COSIM_VALUE_CODING_UNIFORM">
        <description>Midtread uniform quantiser, value_bits bits per value, per-packet scale.</description>
      </entry>
    </enum>
  </enums>
  <messages>
    <message id="42100" name="SPARSE_CONTROL">
      <description>One fragment of an encoded sparse control vector theta[k]. The packed bits (data_bits of them, zero-padded to whole bytes) are cut into chunks of 235 bytes; fragment i carries chunk i, every fragment repeats the header fields.</description>
      <field type="uint32_t" name="k">Control period index.</field>
      <field type="uint16_t" name="n_coeffs">Vector length N.</field>
      <field type="uint8_t" name="basis" enum="COSIM_BASIS">Vector kind.</field>
      <field type="uint8_t" name="index_coding" enum="COSIM_INDEX_CODING">Index coding of the support.</field>
      <field type="uint8_t" name="value_coding" enum="COSIM_VALUE_CODING">Value coding.</field>
      <field type="uint8_t" name="value_bits">Bits per value (32, 16 or the uniform quantiser's b).</field>
      <field type="uint16_t" name="n_support">Number s of coefficients sent (complex: conjugate pairs, m in 0..M).</field>
      <field type="float" name="scale">Uniform quantiser scale S (0 for float codings).</field>
      <field type="uint16_t" name="data_bits">Meaningful bits of the packed data (all fragments).</field>
      <field type="uint8_t" name="frag_index">Index of this fragment, 0..frag_count-1.</field>
      <field type="uint8_t" name="frag_count">Number of fragments of this packet.</field>
      <field type="uint8_t[235]" name="data">Chunk frag_index of the packed data; trailing zeros are truncated on the wire.</field>
    </message>
    <message id="42102" name="SPARSE_PLAN">
      <description>One fragment of an encoded sparse plan (theta[k|k], ..., theta[k+H-1|k]) of packetized predictive control: the H vectors' sent halves end to end, one support over the whole plan, coded as SPARSE_CONTROL codes one vector. The packed bits are cut into chunks of 234 bytes; every fragment repeats the header fields. A separate message rather than an extension of SPARSE_CONTROL: a nonzero extension field would follow the data array on the wire and stop MAVLink 2 payload truncation of its trailing zeros.</description>
      <field type="uint32_t" name="k">Period index of the plan's first entry (the period it was computed in).</field>
      <field type="uint16_t" name="n_coeffs">Vector length N of each entry.</field>
      <field type="uint8_t" name="basis" enum="COSIM_BASIS">Vector kind.</field>
      <field type="uint8_t" name="index_coding" enum="COSIM_INDEX_CODING">Index coding of the support.</field>
      <field type="uint8_t" name="value_coding" enum="COSIM_VALUE_CODING">Value coding.</field>
      <field type="uint8_t" name="value_bits">Bits per value (32, 16 or the uniform quantiser's b).</field>
      <field type="uint16_t" name="n_support">Number s of coefficients sent over the whole plan.</field>
      <field type="float" name="scale">Uniform quantiser scale S (0 for float codings).</field>
      <field type="uint16_t" name="data_bits">Meaningful bits of the packed data (all fragments).</field>
      <field type="uint8_t" name="frag_index">Index of this fragment, 0..frag_count-1.</field>
      <field type="uint8_t" name="frag_count">Number of fragments of this packet.</field>
      <field type="uint8_t" name="horizon">H: the number of periods the plan covers (2..32).</field>
      <field type="uint8_t[234]" name="data">Chunk frag_index of the packed data; trailing zeros are truncated on the wire.</field>
    </message>
    <message id="42101" name="PLANT_STATE">
      <description>Sampled plant state x[k] = x_c(kT), sent in double precision because the controller's free response H x[k] needs it.</description>
      <field type="uint32_t" name="k">Period index.</field>
      <field type="uint8_t" name="n_states">Number of valid entries of x.</field>
      <field type="double[16]" name="x">State vector; entries beyond n_states are zero.</field>
      <extensions/>
      <field type="uint32_t" name="plan_first">1 + the period of the newest plan (or theta[k]) the plant holds when it sends x[k]; 0 = not reported. Event-triggered sending only: zero otherwise, so the frame is the one without the extension, byte for byte.</field>
    </message>
  </messages>
</mavlink>
